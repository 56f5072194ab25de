# Two commands for a fresh machine (see README): `make run` and `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: install run test bench

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch==2.13.0 is pinned in pyproject.toml: pip takes its CPU wheel from the machine's disk.
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

install: $(STAMP)

# The service on its embedded defaults (data under ./data). For now: the environment demo.
run: install
	$(BIN)/dualarm env-demo

# The whole test suite (what CI runs).
test: install
	$(BIN)/python -m pytest

bench: install
	$(BIN)/python bench/env_speed.py
