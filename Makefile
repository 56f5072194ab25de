# Two commands for a fresh machine (see README): `make run` and `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: install browser slurm run test demo bench

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch==2.13.0 is pinned in pyproject.toml: pip takes its CPU wheel from the machine's disk.
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

install: $(STAMP)

# The service on its embedded defaults: API and UI on http://127.0.0.1:8000, one embedded worker, data under ./data.
run: install
	$(BIN)/dualarm serve

# Headless Chromium for the browser tests, from Debian's packages where apt works (root); elsewhere the
# browser tests skip and say why.
browser:
	@if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null; \
	else echo "note: chromium and chromium-driver are missing and cannot be installed here (needs root and apt): the browser tests will skip"; fi

# A single-node Slurm cluster (slurmctld + slurmd from Debian's slurm-wlm, munge) for the Slurm tests, where
# root and apt allow; elsewhere the Slurm tests skip and say why.
slurm:
	@scripts/slurm_local.sh

# The whole test suite, then the curl smoke run against a live server (what CI runs).
test: install browser slurm
	$(BIN)/python -m pytest
	scripts/smoke.sh $(BIN)/dualarm

# The environment demo: the scripted oracle inserts the peg with each action space.
demo: install
	$(BIN)/dualarm env-demo

bench: install
	$(BIN)/python bench/env_speed.py
