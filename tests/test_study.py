"""The ``smoke`` study end to end through a live ``dualarm serve`` with two real workers: its runs train, each
run's evaluations are queued when it succeeds, the report has all five panels from real data, every panel's
CSV exports, a cancelled study stops, bad requests get a 422 naming the field, and the report view draws in
headless Chromium without a console error."""

import csv
import io
import json
import os
import re
import subprocess
import sys
import time
import urllib.error
import urllib.request

import pytest

from tests.app.test_ui import CHROMIUM, DRIVER, browser, chart_data, console_errors, shot, wait_js  # noqa: F401 (fixture)
from tests.conftest import free_port, wait_healthy

pytestmark = pytest.mark.slow
PANELS = ["learning", "disturbance", "peg_offset", "q_desired", "transfer"]


class Api:
    def __init__(self, base: str) -> None:
        self.base = base

    def raw(self, method: str, path: str, body=None) -> tuple[int, bytes]:
        req = urllib.request.Request(self.base + path, method=method, data=json.dumps(body).encode() if body is not None else None,
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=60) as resp:
                return resp.status, resp.read()
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read()

    def call(self, method: str, path: str, body=None, status: int = 200):
        code, data = self.raw(method, path, body)
        assert code == status, (code, data[:2000])
        return json.loads(data)


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("study")
    port = free_port()
    env = {**os.environ, "DUALARM_DATA_DIR": str(tmp / "data"), "DUALARM_PORT": str(port), "DUALARM_WORKERS": "2",
           "DUALARM_VISER_PORT": "0", "DUALARM_HEARTBEAT_S": "0.5", "DUALARM_POLL_S": "0.2", "DUALARM_MAX_SWEEP_RUNS": "50"}
    log = open(tmp / "server.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "dualarm.cli", "serve"], env=env, stdout=log, stderr=subprocess.STDOUT)
    wait_healthy(port)
    yield Api(f"http://127.0.0.1:{port}")
    proc.send_signal(2)
    proc.wait(timeout=60)
    log.close()


def _wait(api, study_id, timeout=420):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        study = api.call("GET", f"/api/studies/{study_id}")
        if study["status"] in ("finished", "cancelled") and study["jobs_finished"] == len(study["run_ids"]) + len(study["evaluation_ids"]):
            return study
        time.sleep(1)
    raise AssertionError(f"study {study_id} did not finish in {timeout} s: {study}")


@pytest.mark.parametrize("body, loc", [
    ({"study": "papers"}, ["body", "study"]),
    ({"study": "smoke", "colour": 1}, ["body", "colour"]),
    ({"study": "smoke", "overrides": {"grid": {"sed": [0]}}}, ["body", "overrides", "grid", "sed"]),
    ({"study": "smoke", "overrides": {"evaluations": {"transfer": {"episodes": -1}}}}, ["body", "overrides", "evaluations", "transfer", "episodes"]),
    ({"study": "smoke", "overrides": {"grid": {"seed": list(range(20))}}}, ["body", "overrides", "grid"]),  # 120 runs > 50
    ({"study": "smoke", "overrides": {"run": {"total_timesteps": 0}}}, ["body", "overrides", "run", "total_timesteps"]),
    ({"study": "smoke", "overrides": {"run_for": [{"only": {"action_space": ["joint_position"]}, "set": {"total_timesteps": 0}}]}},
     ["body", "overrides", "run_for", 0, "set", "total_timesteps"]),
])
def test_bad_studies_get_a_422_naming_the_field(api, body, loc):
    code, data = api.raw("POST", "/api/studies", body)
    assert code == 422, data
    detail = json.loads(data)["detail"]
    assert detail[0]["loc"][: len(loc)] == loc, detail
    assert api.call("GET", "/api/studies") == []  # nothing was created
    assert api.raw("GET", "/api/studies/99")[0] == 404


def test_a_cancelled_study_stops_and_queues_nothing_more(api):
    study = api.call("POST", "/api/studies", {"study": "smoke", "name": "to cancel", "overrides": {"grid": {"seed": [5]}}}, status=201)
    cancelled = api.call("POST", f"/api/studies/{study['id']}/cancel", status=202)
    assert cancelled["status"] == "cancelled" and cancelled["cancelled_at"]
    study = _wait(api, study["id"], timeout=120)
    runs = [api.call("GET", f"/api/runs/{i}") for i in study["run_ids"]]
    assert all(r["status"] in ("cancelled", "succeeded") for r in runs), [r["status"] for r in runs]
    assert sum(r["status"] == "cancelled" for r in runs) >= 4  # at most the two that were already running finish
    before = study["evaluation_ids"]
    time.sleep(2)
    assert api.call("GET", f"/api/studies/{study['id']}")["evaluation_ids"] == before  # nothing queued after the cancel
    report = api.call("GET", f"/api/studies/{study['id']}/report")
    assert report["panels"]["learning"]["verdict"] == "pending" and "cancelled" in " ".join(report["panels"]["learning"]["missing"])


def test_a_study_created_twice_with_one_key_is_created_once(api):
    body = json.dumps({"study": "smoke", "name": "keyed", "overrides": {
        "grid": {"action_space": ["joint_position"], "clearance_mm": [2.0]}, "evaluations": {"disturbance": None, "peg_offset": None, "transfer": None}}})
    ids = []
    for _ in range(2):
        req = urllib.request.Request(api.base + "/api/studies", method="POST", data=body.encode(),
                                     headers={"Content-Type": "application/json", "Idempotency-Key": "study-key-1"})
        with urllib.request.urlopen(req, timeout=30) as resp:
            assert resp.status == 201
            ids.append(json.loads(resp.read())["id"])
    assert ids[0] == ids[1]
    assert sum(1 for s in api.call("GET", "/api/studies") if s["name"] == "keyed") == 1
    assert len(api.call("GET", f"/api/studies/{ids[0]}")["run_ids"]) == 1
    api.call("POST", f"/api/studies/{ids[0]}/cancel", status=202)


RATE_KEYS = ("rate", "last", "last_k", "success", "inserted", "reference_inserted", "recovered", "iqm", "iqm_success", "mean",
             "mean_success")


def _rates_without_interval(node, path="") -> list[str]:
    """Every success rate in a report's JSON sits beside its interval: ``ci`` for ``rate``, ``<name>_ci``
    otherwise. Returns the paths of the rates that do not."""
    bad = []
    if isinstance(node, dict):
        for k, v in node.items():
            if k in RATE_KEYS and isinstance(v, (int, float)) and not isinstance(v, bool):
                if ("ci" if k == "rate" else f"{k}_ci") not in node:
                    bad.append(f"{path}.{k}")
            bad += _rates_without_interval(v, f"{path}.{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            bad += _rates_without_interval(v, f"{path}[{i}]")
    return bad


@pytest.fixture(scope="module")
def smoke_study(api):
    study = api.call("POST", "/api/studies", {"study": "smoke", "name": "smoke end to end"}, status=201)
    assert len(study["run_ids"]) == 6 and study["evaluations_planned"] == 15 and study["evaluation_ids"] == []
    return _wait(api, study["id"])


def test_smoke_study_runs_its_evaluations_on_success_and_fills_every_panel(api, smoke_study):
    s = smoke_study
    assert s["status"] == "finished" and s["runs"] == {"succeeded": 6} and s["evaluations"] == {"succeeded": 15}
    assert s["progress"] == 1.0
    evals = [api.call("GET", f"/api/evaluations/{i}") for i in s["evaluation_ids"]]
    kinds = sorted((e["run_id"], e["config"]["kind"]) for e in evals)
    runs = {i: api.call("GET", f"/api/runs/{i}") for i in s["run_ids"]}
    expected = sorted((i, k) for i, r in runs.items() for k in ("disturbance_recovery", "peg_offset")
                      + (("transfer",) if r["clearance_mm"] == 2.0 else ()))
    assert kinds == expected  # queued by the study, one per run and evaluation that applies
    report = api.call("GET", f"/api/studies/{s['id']}/report")
    panels = report["panels"]
    assert list(panels) == PANELS
    for name, p in panels.items():
        # smoke runs learn nothing: every claim is undecided, with its reason in numbers, and none refuted
        assert p["verdict"] == "inconclusive" and p["missing"] == [], (name, p["verdict"], p["missing"])
        assert p["claim"] and all(c["verdict"] == "inconclusive" and c["why"] for c in p["claims"]), (name, p["claims"])
    assert "0 of 1 runs converged" in panels["learning"]["claims"][0]["why"]
    assert _rates_without_interval(panels) == []
    learning = panels["learning"]["data"]["groups"]
    assert len(learning) == 6 and all(len(g["env_steps"]["x"]) and g["final"]["mean"] is not None for g in learning)
    dist = panels["disturbance"]["data"]["groups"]
    assert len(dist) == 6 and all(g["episodes"] == 2 for g in dist) and panels["disturbance"]["data"]["caps"] == [30]
    assert all(g["mean_duration"] <= 30 for g in dist)
    assert len(panels["peg_offset"]["data"]["points"]) == 18
    q = panels["q_desired"]["data"]
    assert len(q["arms"]) == 2 and len(q["arms"][0]["joints"]) == 7 and q["window"][0] == 10 and len(q["steps"]) == 30
    assert runs[q["run_id"]]["action_space"] == "joint_position"
    assert [b["action_space"] for b in panels["transfer"]["data"]["bars"]] == ["joint_position", "cartesian_impedance", "variable_impedance"]
    assert "real Franka" in panels["transfer"]["note"]
    assert list(report["provenance"]["code"].values()) == [21] and report["provenance"]["torch"]
    # every panel exports as CSV, with the code version behind each row
    for name, n_rows in (("learning", None), ("disturbance", 6 * 6), ("peg_offset", 18), ("q_desired", 2 * 7 * 30), ("transfer", 3)):
        code, data = api.raw("GET", f"/api/studies/{s['id']}/report/{name}.csv")
        assert code == 200
        rows = list(csv.reader(io.StringIO(data.decode())))
        assert rows[0][-1] == "code" and all(r[-1].startswith(("git:", "dualarm")) for r in rows[1:]), rows[:2]
        if n_rows is not None:
            assert len(rows) - 1 == n_rows, name
    assert api.raw("GET", f"/api/studies/{s['id']}/report/nonsense.csv")[0] == 422


def test_a_report_of_one_clearance_holds_its_runs_and_their_evaluations_only(api, smoke_study):
    """``?clearance_mm=2``: the 2 mm runs and their evaluations (a finished part of a study judged while the rest
    trains); the claim about 0.5 mm is not judged; the study itself is reported whole; a clearance the study
    does not have is a 422 naming the field, the value and what is allowed."""
    s = smoke_study
    runs = {i: api.call("GET", f"/api/runs/{i}") for i in s["run_ids"]}
    at_2mm = sorted(i for i, r in runs.items() if r["clearance_mm"] == 2.0)
    report = api.call("GET", f"/api/studies/{s['id']}/report?clearance_mm=2")
    panels = report["panels"]
    assert report["scope"] == {"clearance_mm": [2.0], "run_ids": at_2mm} and report["study"]["runs"] == {"succeeded": 6}
    assert sorted(i for g in panels["learning"]["data"]["groups"] for i in g["run_ids"]) == at_2mm
    assert {g["clearance_mm"] for g in panels["disturbance"]["data"]["groups"]} == {2.0}
    assert len(panels["peg_offset"]["data"]["points"]) == 9 and runs[panels["q_desired"]["data"]["run_id"]]["clearance_mm"] == 2.0
    second = panels["learning"]["claims"][1]
    assert second["verdict"] == "inconclusive" and second["why"] == "not judged: this report holds the runs at 2 mm only"
    assert panels["learning"]["csv_url"].endswith("/report/learning.csv?clearance_mm=2")
    code, data = api.raw("GET", f"/api/studies/{s['id']}/report/peg_offset.csv?clearance_mm=2")
    rows = list(csv.reader(io.StringIO(data.decode())))
    assert code == 200 and len(rows) - 1 == 9 and {r[1] for r in rows[1:]} == {"2.0"}
    whole = api.call("GET", f"/api/studies/{s['id']}/report")
    assert whole["scope"] == {"clearance_mm": None, "run_ids": sorted(s["run_ids"])}
    code, body = api.raw("GET", f"/api/studies/{s['id']}/report?clearance_mm=1")
    error = json.loads(body)["detail"][0]
    assert code == 422 and error["loc"] == ["query", "clearance_mm"] and error["input"] == 1.0
    assert "one of the study's clearances [2.0, 0.5]" in error["msg"]


@pytest.mark.skipif(not (CHROMIUM and DRIVER), reason="needs Debian's chromium and chromium-driver (make test installs them where apt works)")
def test_report_view_draws_every_panel(api, smoke_study, browser, tmp_path):  # noqa: F811 (the browser fixture)
    browser.get(api.base + f"/#/studies/{smoke_study['id']}")
    wait_js(browser, "return document.querySelector('[data-panel=transfer] .claims .verdict.inconclusive') !== null", what="the report")
    # every claim of every panel reads inconclusive, with its reason under it
    verdicts = browser.execute_script("return [...document.querySelectorAll('.claims li')].map(li => [li.querySelector('.verdict').textContent, li.querySelector('.muted').textContent])")
    assert len(verdicts) == 9 and all(v == "inconclusive" and why for v, why in verdicts), verdicts
    charts = wait_js(browser, "const k = Object.keys(window.dualarmCharts || {}); return k.length >= 9 && k;", what="the charts")
    assert {"study-learning-2", "study-learning-0.5", "study-disturbance-2", "study-peg_offset-0.5", "study-q_desired-0", "study-transfer"} <= set(charts)
    assert len(chart_data(browser, "study-q_desired-0")) == 1 + 7 + 7  # steps, 7 joints and their reference's 7 (dashed)
    models = browser.execute_script("return document.querySelector('[data-panel=transfer] .models').innerText")
    assert "final" in models and "untrained" in models  # smoke runs never insert: no best model
    assert chart_data(browser, "study-transfer")[0] == ["JP", "CI", "VCI"]
    text = browser.execute_script("return document.querySelector('[data-panel=transfer]').innerText")
    assert "real Franka" in text and "simulation proxy" in text  # the paper's real-robot results are the paper's
    png = browser.execute_script("const m = await import('/js/charts.js'); return m.chartsPng(document.querySelector('[data-panel=learning] .panel-charts'), 'x');")
    assert png.startswith("data:image/png;base64,") and len(png) > 5000
    links = browser.execute_script("return [...document.querySelectorAll('[data-panel=peg_offset] a[href^=\"#/runs/\"]')].map(a => a.textContent)")
    assert set(map(int, links)) == set(smoke_study["run_ids"])
    browser.execute_script("window.scrollTo(0, 0)")
    shot(browser, tmp_path, "study")
    # the report of the 2 mm runs only: the 0.5 mm claim is not judged, the links and the CSVs are of that part
    browser.execute_script("const s = document.querySelector('#study-scope'); s.value = '2'; s.dispatchEvent(new Event('change'));")
    why = wait_js(browser, "const li = document.querySelectorAll('[data-panel=learning] .claims li')[1]; const t = li && li.innerText;"
                           " return t && t.includes('not judged') && t;", what="the 2 mm report")
    assert "this report holds the runs at 2 mm only" in why
    csv_href = browser.execute_script("return document.querySelector('[data-panel=peg_offset] a.csv').getAttribute('href')")
    assert csv_href.endswith("/report/peg_offset.csv?clearance_mm=2")
    links = browser.execute_script("return [...document.querySelectorAll('[data-panel=peg_offset] a[href^=\"#/runs/\"]')].map(a => a.textContent)")
    at_2mm = {i for i in smoke_study["run_ids"] if api.call("GET", f"/api/runs/{i}")["clearance_mm"] == 2.0}
    assert set(map(int, links)) == at_2mm
    assert "Report of the 2 mm runs (3)" in browser.execute_script("return document.querySelector('#study-provenance').innerText")
    assert console_errors(browser) == []
    browser.get(api.base + "/#/studies")
    row = wait_js(browser, f"const a = document.querySelector('#studies a[href=\"#/studies/{smoke_study['id']}\"]'); return a && a.closest('tr').innerText;")
    assert "smoke" in row and "finished" in row
    assert console_errors(browser) == []


@pytest.mark.skipif(not (CHROMIUM and DRIVER), reason="needs Debian's chromium and chromium-driver (make test installs them where apt works)")
def test_the_form_starts_a_study_that_reuses_a_trained_run(api, browser):  # noqa: F811 (the browser fixture)
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    run = _trained(api, seed=4)
    browser.get(api.base + "/#/studies")
    form = wait_js(browser, "return document.querySelector('#study-form')", what="the form")
    Select(form.find_element(By.NAME, "study")).select_by_value("smoke")
    form.find_element(By.NAME, "overrides").send_keys(
        json.dumps({"grid": {"action_space": ["joint_position"], "clearance_mm": [2.0], "seed": [4]}}))
    form.find_element(By.NAME, "reuse_runs").click()
    assert browser.execute_script("return document.querySelector('#study-form').reuse_runs.checked") is True
    form.find_element(By.CSS_SELECTOR, "button[type=submit]").click()
    study_id = int(wait_js(browser, "const m = location.hash.match(/^#\\/studies\\/(\\d+)$/); return m && m[1];", what="the study's page"))
    assert api.call("GET", f"/api/studies/{study_id}")["run_ids"] == [run["id"]]
    assert console_errors(browser) == []


def _trained(api, seed: int) -> dict:
    """A smoke run at joint position, 2 mm, trained through the service (outside any study)."""
    run = api.call("POST", "/api/runs", {"action_space": "joint_position", "clearance_mm": 2.0, "seed": seed, "preset": "smoke"}, status=201)
    end = time.monotonic() + 300
    while (status := api.call("GET", f"/api/runs/{run['id']}")["status"]) != "succeeded":
        assert status in ("queued", "running") and time.monotonic() < end, status
        time.sleep(0.5)
    return run


def _renumbered(node, ids: dict[int, int], study: tuple[int, int]):
    """``node`` with every job id (under run_id, run_ids, evaluation_ids, ... and in "run N" of a text) taken
    through ``ids``, and study ``study[0]``'s links made ``study[1]``'s."""
    if isinstance(node, dict):
        return {k: ([ids.get(i, i) for i in v] if k.endswith("_ids") and isinstance(v, list)
                    else ids.get(v, v) if k in ("run_id", "evaluation_id") and isinstance(v, int)
                    else _renumbered(v, ids, study)) for k, v in node.items()}
    if isinstance(node, list):
        return [_renumbered(v, ids, study) for v in node]
    if isinstance(node, str):
        node = re.sub(r"\b(run|evaluation) (\d+)", lambda m: f"{m[1]} {ids.get(int(m[2]), int(m[2]))}", node)
        return node.replace(f"/api/studies/{study[0]}/", f"/api/studies/{study[1]}/")
    return node


def _differences(a, b, path="") -> list[str]:
    """Where ``a`` and ``b`` differ, as paths with both values."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b), key=str) for d in _differences(a.get(k), b.get(k), f"{path}.{k}")]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{path}[{i}]")]
    return [] if a == b else [f"{path}: {str(a)[:200]} != {str(b)[:200]}"]


def test_a_study_carried_in_a_bundle_reports_the_same(api, smoke_study, tmp_path):
    """Through the CLI, as a user carries a study to another service: exported, imported (here into the same
    service, as a second study), it holds the same jobs under new ids and its report is the first one's."""
    out = tmp_path / "study.tar.gz"
    cli = [sys.executable, "-m", "dualarm.cli"]
    done = subprocess.run([*cli, "export", "study", str(smoke_study["id"]), "--out", str(out), "--url", api.base],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and f"study {smoke_study['id']} -> {out}" in done.stdout, done.stderr
    done = subprocess.run([*cli, "import", str(out), "--url", api.base], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "import " in done.stdout, done.stderr
    row = api.call("GET", "/api/imports")[0]
    ids = {int(k): v for k, v in row["job_ids"].items()}
    assert set(ids) == set(smoke_study["run_ids"]) | set(smoke_study["evaluation_ids"]) and row["summary"]["requeued"] == []
    copy = api.call("GET", f"/api/studies/{row['study_id']}")
    assert copy["status"] == "finished" and copy["runs"] == {"succeeded": 6} and copy["evaluations"] == {"succeeded": 15}
    assert copy["run_ids"] == sorted(ids[i] for i in smoke_study["run_ids"])
    first = api.call("GET", f"/api/studies/{smoke_study['id']}/report")
    second = api.call("GET", f"/api/studies/{row['study_id']}/report")
    # the replayed episode is the copy's own (recorded episodes get new ids too), the same episode
    q_first, q_second = first["panels"]["q_desired"]["data"], second["panels"]["q_desired"]["data"]
    old_episode, new_episode = q_first.pop("episode_id"), q_second.pop("episode_id")
    assert new_episode != old_episode and api.call("GET", f"/api/episodes/{new_episode}")["run_id"] == ids[q_first["run_id"]]
    differences = _differences(second["panels"], _renumbered(first["panels"], ids, (smoke_study["id"], row["study_id"])))
    assert not differences, "\n".join(differences)
    done = subprocess.run([*cli, "import", str(out), "--url", api.base], capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and "was imported already" in done.stderr  # once


def test_a_study_takes_a_run_already_trained_instead_of_training_it_again(api):
    """``dualarm study --reuse-runs``: a run trained before the study with exactly a grid point's config is that
    point's run: nothing trains again, the study's evaluations run on it and its learning panel reads it."""
    run = _trained(api, seed=3)
    grid = ["--set", 'grid.action_space=["joint_position"]', "--set", "grid.clearance_mm=[2.0]", "--set", "grid.seed=[3]"]
    done = subprocess.run([sys.executable, "-m", "dualarm.cli", "study", "smoke", *grid, "--reuse-runs", "--wait", "--url", api.base],
                          capture_output=True, text=True, timeout=420)
    made = re.search(r"study (\d+) \(smoke\): 1 runs \(1 succeeded\)", done.stdout)
    assert done.returncode == 0 and made, (done.stdout, done.stderr)
    study = api.call("GET", f"/api/studies/{made.group(1)}")
    assert study["run_ids"] == [run["id"]] and study["evaluations"] == {"succeeded": 3}, study
    report = api.call("GET", f"/api/studies/{study['id']}/report")
    assert [g["run_ids"] for g in report["panels"]["learning"]["data"]["groups"]] == [[run["id"]]], report["panels"]["learning"]["data"]
