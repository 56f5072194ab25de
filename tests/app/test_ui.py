"""The browser UI in a real headless Chromium (Debian's chromium + chromium-driver, driven by selenium) against
a live `dualarm serve` (real worker, real training, temporary database). Screenshots of every view go to the
test's tmp dir. Skips, with the reason, only where Chromium or its driver is missing (`make test` installs
them where apt works)."""

import json
import math
import os
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from tests.conftest import free_port, wait_healthy

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not (CHROMIUM and DRIVER), reason="needs Debian's chromium and chromium-driver (apt-get install chromium chromium-driver; make test does it where apt works)"),
]
SMOKE = {"action_space": "cartesian_impedance", "clearance_mm": 2, "seed": 0, "preset": "smoke"}


class Server:
    def __init__(self, base: str, data_dir: Path) -> None:
        self.base = base
        self.data_dir = data_dir

    def call(self, method: str, path: str, body=None):
        req = urllib.request.Request(self.base + path, method=method, data=json.dumps(body).encode() if body is not None else None,
                                     headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=30) as resp:
            return json.loads(resp.read() or b"null")

    def wait(self, path: str, timeout: float = 240):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            job = self.call("GET", path)
            if job["status"] in ("succeeded", "failed", "cancelled"):
                assert job["status"] == "succeeded", job
                return job
            time.sleep(0.5)
        raise AssertionError(f"{path} did not finish in {timeout} s")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ui")
    port = free_port()
    env = {**os.environ, "DUALARM_DATA_DIR": str(tmp / "data"), "DUALARM_PORT": str(port), "DUALARM_WORKERS": "1", "DUALARM_VISER_PORT": "0",
           "DUALARM_HEARTBEAT_S": "0.5", "DUALARM_POLL_S": "0.2"}
    log = open(tmp / "server.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "dualarm.cli", "serve"], env=env, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    wait_healthy(port)
    yield Server(base, tmp / "data")
    proc.send_signal(2)
    proc.wait(timeout=60)
    log.close()


@pytest.fixture(scope="module")
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1400,1000"):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})  # console_errors() reads them
    driver = webdriver.Chrome(service=Service(DRIVER), options=options)
    driver.set_script_timeout(30)
    yield driver
    driver.quit()


def wait_js(driver, script: str, timeout: float = 30, what: str = ""):
    end = time.monotonic() + timeout
    value = None
    while time.monotonic() < end:
        value = driver.execute_script(script)
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what or script} (last value {value!r})")


def console_errors(driver) -> list[str]:
    """The page's console errors since the last call (a missing favicon is not one)."""
    return [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE" and "favicon.ico" not in e["message"]]


def shot(driver, tmp_path, name):
    path = Path(tmp_path) / f"{name}.png"
    driver.save_screenshot(str(path))
    assert path.stat().st_size > 10_000  # a rendered page, not a blank one


def chart_data(driver, chart_id):
    return driver.execute_script(f"const c = window.dualarmCharts && window.dualarmCharts[{json.dumps(chart_id)}]; return c ? c.data : null;")


def test_submit_a_run_through_the_form_then_table_and_live_curve(server, browser, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    browser.get(server.base + "/#/submit")
    wait_js(browser, "return document.querySelector('#run-form') !== null", what="the submit form")
    form = browser.find_element(By.ID, "run-form")
    Select(form.find_element(By.NAME, "action_space")).select_by_visible_text("cartesian_impedance")
    Select(form.find_element(By.NAME, "preset")).select_by_visible_text("smoke")
    form.find_element(By.NAME, "seed").clear()
    form.find_element(By.NAME, "seed").send_keys("7")
    shot(browser, tmp_path, "submit")
    form.find_element(By.CSS_SELECTOR, "button[type=submit]").click()
    run_id = int(wait_js(browser, "const m = location.hash.match(/^#\\/runs\\/(\\d+)$/); return m && m[1];", what="the run page"))
    # the table lists it
    browser.get(server.base + "/#/runs")
    row = wait_js(browser, f"const r = document.querySelector('tr[data-run-id=\"{run_id}\"]'); return r && r.innerText;", what="the run's row")
    assert "cartesian_impedance-2mm-smoke-seed7" in row
    shot(browser, tmp_path, "runs")
    # its success-rate curve fills in as the run trains (the page refreshes itself)
    browser.get(server.base + f"/#/runs/{run_id}")
    server.wait(f"/api/runs/{run_id}")
    data = wait_js(browser, "const c = window.dualarmCharts['run-eval/success_rate']; return c && c.data[0].length >= 5 && c.data;",
                   timeout=30, what="the success-rate chart's points")
    assert data[0] == [60, 120, 180, 240, 300]  # env steps of the smoke preset's evaluations
    assert all(0.0 <= v <= 1.0 for v in data[1])
    # the service's success, physical, has its own chart at the same evaluations, never above the inserted share
    physical = wait_js(browser, "const c = window.dualarmCharts['run-eval/physical_success_rate']; return c && c.data[0].length >= 5 && c.data;",
                       timeout=30, what="the physical-success chart's points")
    assert physical[0] == data[0] and all(p <= v for p, v in zip(physical[1], data[1], strict=True))
    lengths = chart_data(browser, "run-train/episode_length")
    assert lengths[0] == [30 * k for k in range(1, 11)] and set(lengths[1]) == {30}
    # the page refreshes itself every few seconds: it shows the end without a reload
    wait_js(browser, "return document.querySelector('#run-summary').innerText.includes('succeeded')", timeout=20,
            what="the run page to show succeeded")
    assert browser.find_element(By.ID, "model-link").get_attribute("href").endswith(f"/api/runs/{run_id}/model")
    shot(browser, tmp_path, "run")


def test_the_run_form_fills_in_the_presets_run_options_by_action_space(server, browser, tmp_path):
    """The recipe preset (jobs/presets/recipe.toml) gives each action space its options: the form shows them as
    what the request will send, and fills them in again when the preset or the action space changes."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    browser.get(server.base + "/#/submit")
    wait_js(browser, "return document.querySelector('#run-form') !== null", what="the submit form")
    form = browser.find_element(By.ID, "run-form")
    value = lambda name: form.find_element(By.NAME, name).get_attribute("value")
    checked = lambda name: form.find_element(By.NAME, name).is_selected()
    assert value("demonstrations") == "0" and browser.find_element(By.ID, "preset-options").text == ""
    Select(form.find_element(By.NAME, "action_space")).select_by_visible_text("variable_impedance")
    Select(form.find_element(By.NAME, "preset")).select_by_visible_text("recipe")
    assert (value("demonstrations"), value("demo_batch_share"), value("bc_weight"), value("bc_pretrain_steps")) == ("100", "0.5", "20", "10000")
    assert (value("dagger_rounds"), value("total_timesteps")) == ("4", "60000")
    assert checked("critic_layer_norm") and checked("normalize_observations") and not checked("q_filter")
    assert json.loads(value("overrides")) == {"learning_rate_final": 1e-4}
    assert "filled in from the recipe preset: demonstrations" in browser.find_element(By.ID, "preset-options").text
    shot(browser, tmp_path, "submit-recipe")
    Select(form.find_element(By.NAME, "action_space")).select_by_visible_text("joint_position")
    assert (value("bc_weight"), value("bc_pretrain_steps"), value("dagger_rounds"), value("total_timesteps")) == ("0", "0", "0", "")
    assert checked("joint_residual") and checked("q_filter")
    assert json.loads(value("overrides")) == {"learning_rate_final": 3e-4, "learning_rate_final_at": 0.9}
    Select(form.find_element(By.NAME, "preset")).select_by_visible_text("smoke")  # back to the defaults
    assert (value("demonstrations"), value("overrides"), checked("joint_residual"), checked("q_filter")) == ("0", "", False, True)


def test_a_422_message_shows_next_to_the_bad_field(server, browser, tmp_path):
    from selenium.webdriver.common.by import By

    browser.get(server.base + "/#/submit")
    wait_js(browser, "return document.querySelector('#run-form') !== null")
    form = browser.find_element(By.ID, "run-form")
    form.find_element(By.NAME, "clearance_mm").clear()
    form.find_element(By.NAME, "clearance_mm").send_keys("20")
    form.find_element(By.CSS_SELECTOR, "button[type=submit]").click()
    msg = wait_js(browser, "const s = document.querySelector('#run-form [data-error-for=clearance_mm]'); return s && s.textContent;", what="the field's error")
    assert "less than or equal to 10" in msg
    assert browser.execute_script("return document.querySelector('#run-form [data-error-for=seed]').textContent") == ""
    assert "#/submit" in browser.current_url  # nothing was queued, the form stays
    shot(browser, tmp_path, "submit-422")


def test_the_runs_page_lists_the_alive_workers_with_their_slurm_jobs(server, browser):
    from storage import queue
    from storage.db import Database

    db = Database(f"sqlite:///{server.data_dir / 'dualarm.db'}")
    try:
        # a worker row as a Slurm array task registers it (tests/test_slurm.py makes real ones)
        queue.register_worker(db, "node7-4242-abcdef", "node7", 4242, "cpu", slurm_job_id="77_3", slurm_node="node7")
        browser.get(server.base + "/#/runs")
        line = wait_js(browser, "const l = document.querySelector('#workers-line'); return l && l.innerText.includes('77_3') && l.innerText;",
                       what="the workers line with the Slurm worker")
        assert "Workers: 2 alive" in line and "node7 (cpu, idle, Slurm job 77_3 on node7)" in line, line
        queue.worker_heartbeat(db, "node7-4242-abcdef", "stopped", None)
        line = wait_js(browser, "const l = document.querySelector('#workers-line'); return l && !l.innerText.includes('77_3') && l.innerText;",
                       what="the stopped worker to leave the line")
        assert line.startswith("Workers: 1 alive") and "Slurm" not in line, line
    finally:
        db.dispose()


def test_compare_draws_a_band_for_a_group_of_seeds(server, browser, tmp_path):
    ids = [server.call("POST", "/api/runs", {**SMOKE, "seed": s})["id"] for s in (1, 2)]
    for i in ids:
        server.wait(f"/api/runs/{i}")
    browser.get(server.base + f"/#/compare?ids={ids[0]},{ids[1]}&mode=grouped&name=train/episode_length")
    meta = wait_js(browser, "const c = window.dualarmCharts['compare']; return c && c.dualarm;", what="the compare chart")
    assert meta["bands"] == 1  # one group (cartesian_impedance, 2 mm) of two seeds
    data = chart_data(browser, "compare")
    hi, mean, lo = data[1], data[2], data[3]
    pairs = [(h, m, l) for h, m, l in zip(hi, mean, lo) if m is not None]
    assert len(pairs) > 50 and all(h >= m >= l for h, m, l in pairs)
    assert all(abs(m - 30) < 1e-9 for _, m, _ in pairs)  # every smoke episode is 30 steps: mean 30, std 0
    shot(browser, tmp_path, "compare")
    browser.get(server.base + f"/#/compare?ids={ids[0]},{ids[1]}&mode=overlay")
    wait_js(browser, "const c = window.dualarmCharts['compare']; return c && c.dualarm.nSeries === 2;", what="an overlay of two runs")
    # with no series named it overlays the service's success (physical), not the inserted share
    assert browser.execute_script("return document.getElementById('cmp-name').value") == "eval/physical_success_rate"
    shot(browser, tmp_path, "compare-overlay")


def test_episode_view_shows_actions_distance_and_the_disturbance_window(server, browser, tmp_path):
    run = server.call("POST", "/api/runs", {**SMOKE, "action_space": "joint_position", "seed": 3})
    server.wait(f"/api/runs/{run['id']}")
    ev = server.call("POST", f"/api/runs/{run['id']}/evaluations", {"kind": "disturbance", "settings": [30], "episodes": 1, "record": 1})
    server.wait(f"/api/evaluations/{ev['id']}")
    browser.get(server.base + f"/#/runs/{run['id']}")
    # one setting: the evaluation is its numbers, not a chart of one point
    result = wait_js(browser, f"const p = document.querySelector('p.eval-result[data-evaluation-id=\"{ev['id']}\"]'); return p && p.innerText;",
                     what="the evaluation's result")
    summary = server.call("GET", f"/api/evaluations/{ev['id']}")["summary"][0]
    assert result.startswith(f"{summary['physical_success_rate']:.2f} physical success") and "over 1 episodes" in result
    assert not browser.execute_script(f"return window.dualarmCharts['eval-{ev['id']}-success'] || null")
    episode_id = int(wait_js(browser, "const r = document.querySelector('tr[data-episode-id]'); return r && r.dataset.episodeId;"))
    # Every episode of the evaluation, with its penetration and physical success, opens under the summary.
    browser.execute_script(f"document.querySelector('details.evaluation-episodes[data-evaluation-id=\"{ev['id']}\"]').open = true")
    cells = wait_js(browser, "const r = document.querySelector('tr.evaluation-episode'); return r && [...r.cells].map((c) => c.textContent);",
                    what="the evaluation's episode rows")
    stored = server.call("GET", f"/api/evaluations/{ev['id']}")["episodes"][0]
    assert cells[5] == ("yes" if stored["physical_success"] else "no")
    assert float(cells[8]) == pytest.approx(stored["max_penetration_mm"], abs=1e-3)
    time.sleep(4)  # past the page's refresh (every 3 s): the opened list stays open
    assert browser.execute_script(f"return document.querySelector('details.evaluation-episodes[data-evaluation-id=\"{ev['id']}\"]').open")
    replay = browser.execute_script("return document.querySelector('tr[data-episode-id] a.replay').getAttribute('href')")
    assert replay == f"/replay/{episode_id}"
    shot(browser, tmp_path, "run-with-evaluation")
    browser.get(server.base + f"/#/episodes/{episode_id}")
    wait_js(browser, "return window.dualarmCharts['episode-distance'] && window.dualarmCharts['episode-actions-1']", what="the episode charts")
    actions = chart_data(browser, "episode-actions-0")
    assert len(actions) == 1 + 7 and len(actions[0]) == 30  # time + the peg arm's 7 desired joint positions
    # ... which are the policy's recorded targets q_desired, not a formula of the action.
    q_target = server.call("GET", f"/api/episodes/{episode_id}")["trajectory"]["q_target"]
    assert actions[1] == pytest.approx([row[0][0] for row in q_target], abs=1e-5)
    distance = chart_data(browser, "episode-distance")
    assert len(distance[0]) == 31 and all(d > 0 for d in distance[1])
    # the push it recovered from, as the report's q_desired panel names it: force and steps (1-based)
    force = server.call("GET", f"/api/episodes/{episode_id}")["meta"]["disturbance_force_n"]
    push = browser.execute_script("const d = document.querySelector('#ep-push'); return d && d.textContent;")
    assert push and push.startswith(f"{math.hypot(*force):.1f} N on the peg") and "during steps 11-30" in push, push
    shot(browser, tmp_path, "episode")


def test_sweep_view_lists_its_runs_and_grouped_curves(server, browser, tmp_path):
    sweep = server.call("POST", "/api/sweeps", {"base": {"preset": "smoke", "clearance_mm": 2, "action_space": "cartesian_impedance"},
                                               "grid": {"seed": [4, 5]}})
    for i in sweep["run_ids"]:
        server.wait(f"/api/runs/{i}")
    browser.get(server.base + f"/#/sweeps/{sweep['id']}")
    wait_js(browser, "return document.querySelectorAll('#sweep-runs tbody tr').length === 2", what="the sweep's runs")
    meta = wait_js(browser, "const c = window.dualarmCharts['sweep']; return c && c.dualarm;", what="the sweep chart")
    assert meta["bands"] == 1
    assert "2 succeeded" in browser.execute_script("return document.querySelector('#sweep-counts').textContent")
    # it plots the service's success (physical) unless asked for the inserted share
    title = "return document.querySelector('#sweep-chart-title').textContent"
    assert browser.execute_script(title).startswith("evaluation physical success")
    browser.execute_script("window.shownSweep = window.dualarmCharts['sweep']; const s = document.querySelector('#sw-metric');"
                           " s.value = 'eval/success_rate'; s.dispatchEvent(new Event('change'));")
    data = wait_js(browser, f"const c = window.dualarmCharts['sweep']; return c !== window.shownSweep && "
                   f"({title.removeprefix('return ')}).startsWith('evaluation: inserted at the end') && c.data;",
                   what="the chart redrawn with the inserted share")
    inserted = server.call("GET", f"/api/sweeps/{sweep['id']}/curves?name=eval/success_rate&points=100")["groups"]
    assert len(inserted) == 1 and data[0] == inserted[0]["x"] and data[2] == pytest.approx(inserted[0]["mean"])  # x, +std, mean, -std
    shot(browser, tmp_path, "sweep")


def test_the_ui_modules_escape_by_default_and_take_their_names_from_the_api(server, browser):
    browser.get(server.base + "/#/runs")
    wait_js(browser, "return document.querySelector('#runs-table') !== null", what="the runs view")
    out = browser.execute_async_script("""
        const done = arguments[arguments.length - 1];
        Promise.all([import('/js/html.js'), fetch('/api/meta').then((r) => r.json())]).then(([m, meta]) => {
          const name = '<img src=x onerror=alert(1)>';
          const row = m.html`<td>${name}</td>${[m.html`<b>${'a&b'}</b>`, m.raw('<i>ok</i>')]}${null}${false}`;
          const statuses = [...document.querySelectorAll('select[name=status] option')].map((o) => o.value).filter(Boolean);
          const spaces = [...document.querySelectorAll('select[name=action_space] option')].map((o) => o.value).filter(Boolean);
          done({ row: String(row), statuses, spaces, meta });
        }).catch((e) => done({ error: String(e) }));
    """)
    assert "error" not in out, out
    assert out["row"] == "<td>&lt;img src=x onerror=alert(1)&gt;</td><b>a&amp;b</b><i>ok</i>"
    assert out["statuses"] == out["meta"]["statuses"] and out["spaces"] == out["meta"]["action_spaces"]


def test_training_success_is_a_rolling_rate_with_a_smoothing_control(server, browser):
    out = browser.execute_async_script("""
        const done = arguments[arguments.length - 1];
        import('/js/views/run.js').then((m) => done({
          two: m.rollingMean([[1, 0], [2, 1], [3, 1], [4, 0]], 2),
          one: m.rollingMean([[1, 0], [2, 1]], 1),
          long: m.rollingMean([[1, 1], [2, 0], [3, 0]], 50),
        })).catch((e) => done({ error: String(e) }));
    """)
    assert "error" not in out, out
    assert out["two"] == [[1, 0], [2, 0.5], [3, 1], [4, 0.5]]
    assert out["one"] == [[1, 0], [2, 1]]
    assert out["long"][-1][0] == 3 and abs(out["long"][-1][1] - 1 / 3) < 1e-12  # fewer than the window: all so far


def test_the_config_in_effect_and_clone_and_edit(server, browser):
    from selenium.webdriver.common.by import By

    original = server.call("POST", "/api/runs", {**SMOKE, "action_space": "joint_position", "seed": 11, "demonstrations": 2,
                                                "curriculum": "start_spread", "demo_batch_share": 0.5, "q_filter": False,
                                                "normalize_observations": True, "overrides": {"net_arch_pi": [8, 8]}, "priority": -5})
    browser.get(server.base + f"/#/runs/{original['id']}")
    rows = wait_js(browser, "const t = document.querySelector('#run-config table'); return t && [...t.querySelectorAll('tr[data-key]')]"
                            ".map((r) => [r.dataset.key, r.classList.contains('changed'), r.cells[1].textContent, r.cells[2].textContent]);",
                   what="the config table")
    table = {key: (changed, value, note) for key, changed, value, note in rows}
    assert table["demonstrations"] == (True, "2", "default 0")
    assert table["curriculum"][0] and table["sac.net_arch_pi"] == (True, "[8,8]", "default [16,16]")
    assert table["seed"][0] is False and table["sac.learning_rate"][0] is False
    # clone and edit: the form filled from the run; change the seed and queue it
    browser.get(server.base + f"/#/submit?clone={original['id']}")
    wait_js(browser, "return document.querySelector('#cloned-from') !== null", what="the filled form")
    form = browser.find_element(By.ID, "run-form")
    assert form.find_element(By.NAME, "demonstrations").get_attribute("value") == "2"
    assert form.find_element(By.NAME, "curriculum").get_attribute("value") == "start_spread"
    assert form.find_element(By.NAME, "demo_batch_share").get_attribute("value") == "0.5"
    assert form.find_element(By.NAME, "normalize_observations").is_selected()  # checkboxes filled from the run too
    assert not form.find_element(By.NAME, "q_filter").is_selected() and not form.find_element(By.NAME, "critic_layer_norm").is_selected()
    seed = form.find_element(By.NAME, "seed")
    seed.clear()
    seed.send_keys("12")
    form.find_element(By.CSS_SELECTOR, "button[type=submit]").click()
    clone_id = int(wait_js(browser, "const m = location.hash.match(/^#\\/runs\\/(\\d+)$/); return m && m[1];", what="the new run's page"))
    assert clone_id != original["id"]
    first, second = (server.call("GET", f"/api/runs/{i}")["config"] for i in (original["id"], clone_id))
    assert second == {**first, "seed": 12}
    for run_id in (original["id"], clone_id):
        server.call("POST", f"/api/runs/{run_id}/cancel")
