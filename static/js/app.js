// dualarm browser UI: hash routes, one view at a time, data only from the REST API (api.js).
import { api, ApiError, query } from "/js/api.js";
import { destroyCharts, lineChart, linspace, meanStd } from "/js/charts.js";
import { duration, esc, fmt, num, progressBar, statusBadge, when } from "/js/format.js";
import { fieldErrorSpans, showFieldErrors } from "/js/forms.js";
import { loadMeta, options } from "/js/meta.js";

const main = document.getElementById("app");
// Each view renders into its own fresh element: a view still loading when the user moves on writes into its
// detached element, never over the next view.
let current = main;
function mount() {
  const root = document.createElement("div");
  main.replaceChildren(root);
  current = root;
  return root;
}
const REFRESH_MS = 3000;
let timers = [];

// --- small helpers -----------------------------------------------------------------------------
function every(root, ms, fn) {
  // refresh while this view is the one shown
  if (root !== current) return;
  const id = setInterval(() => { if (root !== current) clearInterval(id); else fn(); }, ms);
  timers.push(id);
}
function showError(err) {
  const msg = err instanceof ApiError ? `HTTP ${err.status}: ${typeof err.detail === "string" ? err.detail : JSON.stringify(err.detail)}` : String(err);
  current.insertAdjacentHTML("afterbegin", `<p class="error" data-role="error">${esc(msg)}</p>`);
}
function params() {
  const [, q = ""] = location.hash.split("?");
  return new URLSearchParams(q);
}

// --- router ------------------------------------------------------------------------------------
const routes = [
  [/^#\/runs\/(\d+)$/, (m) => runView(+m[1])],
  [/^#\/episodes\/(\d+)$/, (m) => episodeView(+m[1])],
  [/^#\/sweeps\/(\d+)$/, (m) => sweepView(+m[1])],
  [/^#\/sweeps$/, () => sweepsView()],
  [/^#\/compare$/, () => compareView()],
  [/^#\/submit$/, () => submitView()],
  [/^#\/runs$/, () => runsView()],
];

async function route() {
  timers.forEach(clearInterval);
  timers = [];
  destroyCharts();
  const hash = location.hash.split("?")[0] || "#/runs";
  document.querySelectorAll("nav a").forEach((a) => a.classList.toggle("active", hash.startsWith(`#/${a.dataset.nav}`)));
  for (const [re, view] of routes) {
    const m = hash.match(re);
    if (m) {
      try { await view(m); } catch (err) { showError(err); }
      main.dataset.view = hash.split("/")[1];
      return;
    }
  }
  location.hash = "#/runs";
}
window.addEventListener("hashchange", route);

// --- runs ----------------------------------------------------------------------------------------
const runsState = { status: "", action_space: "", clearance_mm: "", preset: "", sort: "-id", limit: 50, offset: 0, selected: new Set() };

async function runsView() {
  const root = mount();
  const s = runsState;
  const m = await loadMeta();
  const opt = (values, cur) => `<option value="">all</option>` + options(values, cur);
  root.innerHTML = `
    <h1>Runs</h1>
    <div class="filters">
      <label>status <select name="status">${opt(m.statuses, s.status)}</select></label>
      <label>action space <select name="action_space">${opt(m.action_spaces, s.action_space)}</select></label>
      <label>clearance (mm) <input name="clearance_mm" type="number" step="0.1" min="0.1" max="10" value="${esc(s.clearance_mm)}"></label>
      <label>preset <select name="preset">${opt(m.presets, s.preset)}</select></label>
      <button id="compare-selected" class="secondary" disabled>Compare selected</button>
    </div>
    <div class="pager"><button class="secondary" id="prev">‹ prev</button><span id="page-info" class="muted"></span><button class="secondary" id="next">next ›</button></div>
    <table id="runs-table"><thead><tr>
      <th></th><th data-sort="id">id</th><th>name</th><th data-sort="action_space">action space</th><th data-sort="clearance_mm">clearance</th>
      <th data-sort="seed">seed</th><th data-sort="preset">preset</th><th data-sort="status">status</th><th data-sort="timesteps_done">progress</th>
      <th data-sort="latest_success_rate">success</th><th data-sort="started_at">started</th><th>duration</th>
    </tr></thead><tbody></tbody></table>`;
  root.querySelectorAll(".filters select, .filters input").forEach((el) =>
    el.addEventListener("change", () => { s[el.name] = el.value; s.offset = 0; load(); }));
  root.querySelectorAll("th[data-sort]").forEach((th) => th.addEventListener("click", () => {
    const key = th.dataset.sort;
    s.sort = s.sort === `-${key}` ? key : `-${key}`;
    load();
  }));
  root.querySelector("#prev").onclick = () => { s.offset = Math.max(0, s.offset - s.limit); load(); };
  root.querySelector("#next").onclick = () => { s.offset += s.limit; load(); };
  const compareBtn = root.querySelector("#compare-selected");
  compareBtn.onclick = () => { location.hash = `#/compare?ids=${[...s.selected].join(",")}`; };

  async function load() {
    const page = await api.get(`/api/runs${query({ status: s.status, action_space: s.action_space, clearance_mm: s.clearance_mm, preset: s.preset, sort: s.sort, limit: s.limit, offset: s.offset })}`);
    const tbody = root.querySelector("#runs-table tbody");
    if (!tbody) return;
    tbody.innerHTML = page.items.map((r) => `
      <tr data-run-id="${r.id}">
        <td><input type="checkbox" data-select="${r.id}" ${s.selected.has(r.id) ? "checked" : ""}></td>
        <td><a href="#/runs/${r.id}">${r.id}</a></td><td><a href="#/runs/${r.id}">${esc(r.name)}</a></td>
        <td>${esc(r.action_space)}</td><td>${fmt(r.clearance_mm, 1)} mm</td><td>${r.seed}</td><td>${esc(r.preset)}</td>
        <td>${statusBadge(r.status)}</td><td>${progressBar(r.progress)} ${(100 * r.progress).toFixed(0)}%</td>
        <td>${fmt(r.latest_success_rate)}</td><td>${when(r.started_at)}</td><td>${duration(r.duration_s)}</td>
      </tr>`).join("") || `<tr><td colspan="12" class="muted">No runs match. <a href="#/submit">Submit one</a>.</td></tr>`;
    tbody.querySelectorAll("[data-select]").forEach((cb) => cb.addEventListener("change", () => {
      const id = +cb.dataset.select;
      cb.checked ? s.selected.add(id) : s.selected.delete(id);
      compareBtn.disabled = s.selected.size < 1;
    }));
    compareBtn.disabled = s.selected.size < 1;
    root.querySelectorAll("th[data-sort]").forEach((th) => th.classList.toggle("sorted", s.sort.replace("-", "") === th.dataset.sort));
    const last = Math.min(page.offset + page.items.length, page.total);
    root.querySelector("#page-info").textContent = `${page.total ? page.offset + 1 : 0}–${last} of ${page.total}`;
    root.querySelector("#prev").disabled = page.offset === 0;
    root.querySelector("#next").disabled = last >= page.total;
  }
  await load();
  every(root, REFRESH_MS, () => load().catch(() => {}));
}

// --- one run -------------------------------------------------------------------------------------
const RUN_CURVES = [
  ["eval/success_rate", "evaluation success rate", [0, 1]],
  ["train/episode_success", "training episode success", [0, 1]],
  ["train/episode_length", "training episode length (steps)", null],
  ["train/final_goal_distance_mm", "training episode final goal distance (mm)", null],
];

async function runView(id) {
  const root = mount();
  let run = await api.get(`/api/runs/${id}`);
  root.innerHTML = `
    <h1>Run ${id}: <span id="run-name">${esc(run.name)}</span></h1>
    <div class="card" id="run-summary"></div>
    <div class="filters"><label>x-axis <select id="x-axis"><option value="env_steps">env steps</option><option value="epoch">epochs</option></select></label></div>
    <div class="charts">${RUN_CURVES.map(([name, title], i) => `<div class="chart card"><h3>${title}</h3><div id="curve-${i}" data-metric="${name}"></div></div>`).join("")}</div>
    <h2>Evaluations</h2><div id="evaluations"></div>
    <h2>Recorded episodes</h2><div id="episodes"></div>`;
  const xSel = root.querySelector("#x-axis");
  xSel.onchange = () => curves();

  function summary() {
    const r = run;
    const result = r.result || {};
    root.querySelector("#run-summary").innerHTML = `
      <dl class="kv">
        <dt>status</dt><dd>${statusBadge(r.status)} ${r.cancel_requested && r.status === "running" ? "(stopping)" : ""}</dd>
        <dt>progress</dt><dd>${progressBar(r.progress)} ${r.timesteps_done} / ${r.total_timesteps ?? "?"} env steps</dd>
        <dt>latest eval success</dt><dd id="latest-success">${fmt(r.latest_success_rate)}</dd>
        <dt>attempts</dt><dd>${r.attempts} of ${r.max_attempts}</dd>
        <dt>started / finished</dt><dd>${when(r.started_at)} / ${when(r.finished_at)} (${duration(r.duration_s)})</dd>
        ${result.best_success_rate !== undefined ? `<dt>best / final success</dt><dd>${fmt(result.best_success_rate)} / ${fmt(result.final_success_rate)}</dd>` : ""}
        <dt>config</dt><dd><code>${esc(JSON.stringify(r.config))}</code></dd>
      </dl>
      ${r.error ? `<pre class="error-box" id="run-error">${esc(r.error)}</pre>` : ""}
      <p>
        ${["queued", "running"].includes(r.status) ? `<button id="cancel-run">Cancel</button>` : ""}
        ${r.status === "succeeded" || r.timesteps_done > 0 ? `<a href="/api/runs/${id}/model" id="model-link" download>download model (SB3 zip)</a>` : ""}
        · <a href="#/submit?run=${id}">evaluate…</a> · <a href="/api/runs/${id}/metrics?format=csv">metrics CSV</a>
      </p>`;
    const cancel = root.querySelector("#cancel-run");
    if (cancel) cancel.onclick = async () => {
      try { run = await api.post(`/api/runs/${id}/cancel`); summary(); } catch (err) { showError(err); }
    };
  }

  async function curves() {
    const x = xSel.value;
    await Promise.all(RUN_CURVES.map(async ([name, title, yRange], i) => {
      const el = root.querySelector(`#curve-${i}`);
      if (!el) return;
      let series;
      try { series = await api.get(`/api/runs/${id}/metrics${query({ name, max_points: 500, x })}`); } catch { return; }
      if (!series.points.length) { el.innerHTML = `<p class="muted">no points yet</p>`; return; }
      lineChart(el, `run-${name}`, { xLabel: x === "epoch" ? "epoch" : "env steps", yLabel: title, yRange,
        series: [{ label: name, points: series.points.map((p) => [p.x, p.value]) }] });
    }));
  }

  // Re-rendered only when they change (the page refreshes on a timer), and the "every episode" lists the
  // user opened stay open across a re-render.
  let shownEvals = null;
  const openEpisodeLists = new Set();
  async function evaluations() {
    const evals = await api.get(`/api/runs/${id}/evaluations`);
    const el = root.querySelector("#evaluations");
    if (!el) return;
    const snapshot = JSON.stringify(evals);
    if (snapshot === shownEvals) return;
    shownEvals = snapshot;
    if (!evals.length) { el.innerHTML = `<p class="muted">none yet</p>`; return; }
    el.innerHTML = evals.map((e) => `
      <div class="card" data-evaluation-id="${e.id}">
        <b>#${e.id} ${esc(e.config.kind)}</b> ${statusBadge(e.status)} ${progressBar(e.progress)} ${e.episodes_done}/${e.episodes_total} episodes
        ${e.error ? `<pre class="error-box">${esc(e.error)}</pre>` : ""}
        ${e.summary ? `<table><thead><tr><th>setting</th><th>episodes</th><th>success</th><th title="inserted, and no contact deeper than half the clearance while inserted">physical success</th><th>mean length</th><th>mean first success</th><th>mean EE offset (mm)</th><th>max penetration (mm)</th></tr></thead><tbody>
          ${e.summary.map((s) => `<tr><td>${s.setting}</td><td>${s.episodes}</td><td>${fmt(s.success_rate)}</td><td>${fmt(s.physical_success_rate)}</td><td>${fmt(s.mean_episode_length, 0)}</td><td>${fmt(s.mean_first_success_step, 0)}</td><td>${fmt(s.mean_ee_offset_mm, 1)}</td><td>${fmt(s.max_penetration_mm, 3)}</td></tr>`).join("")}
        </tbody></table>
        <details class="evaluation-episodes" data-evaluation-id="${e.id}"><summary>every episode</summary><div class="episode-rows"></div></details><div class="charts"><div class="chart" id="eval-${e.id}-success"></div><div class="chart" id="eval-${e.id}-length"></div></div>` : ""}
      </div>`).join("");
    for (const d of el.querySelectorAll("details.evaluation-episodes")) {
      d.addEventListener("toggle", async () => {
        if (d.open) openEpisodeLists.add(d.dataset.evaluationId); else openEpisodeLists.delete(d.dataset.evaluationId);
        if (!d.open || d.dataset.loaded) return;
        const full = await api.get(`/api/evaluations/${d.dataset.evaluationId}`);
        d.dataset.loaded = "1";
        d.querySelector(".episode-rows").innerHTML = `<table><thead><tr><th>setting</th><th>episode</th><th>seed</th><th>steps</th><th>inserted</th><th>physical</th><th>first success</th><th>final distance (mm)</th><th>max penetration (mm)</th><th>while inserted (mm)</th></tr></thead><tbody>
          ${full.episodes.map((x) => `<tr class="evaluation-episode"><td>${x.setting}</td><td>${x.episode}</td><td>${x.seed}</td><td>${x.episode_length}</td><td>${x.success ? "yes" : "no"}</td><td>${x.physical_success === null ? "-" : x.physical_success ? "yes" : "no"}</td><td>${x.first_success_step ?? "-"}</td><td>${fmt(x.final_goal_distance_mm, 1)}</td><td>${fmt(x.max_penetration_mm, 3)}</td><td>${fmt(x.max_penetration_inserted_mm, 3)}</td></tr>`).join("")}</tbody></table>`;
      });
      if (openEpisodeLists.has(d.dataset.evaluationId)) d.open = true;
    }
    for (const e of evals) {
      if (!e.summary || !e.summary.length) continue;
      const unit = e.config.kind === "disturbance" ? "force (N)" : e.config.kind === "peg_offset" ? "peg offset (mm)" : "setting";
      lineChart(root.querySelector(`#eval-${e.id}-success`), `eval-${e.id}-success`, { xLabel: unit, yLabel: "success rate", yRange: [0, 1], height: 180,
        series: [{ label: "success rate", points: e.summary.map((s) => [s.setting, s.success_rate]) }] });
      lineChart(root.querySelector(`#eval-${e.id}-length`), `eval-${e.id}-length`, { xLabel: unit, yLabel: "steps", height: 180,
        series: [{ label: "mean episode length", points: e.summary.map((s) => [s.setting, s.mean_episode_length]) },
                 { label: "mean first success step", points: e.summary.filter((s) => s.mean_first_success_step !== null).map((s) => [s.setting, s.mean_first_success_step]) }] });
    }
  }

  async function episodes() {
    const eps = await api.get(`/api/runs/${id}/episodes`);
    const el = root.querySelector("#episodes");
    if (!el) return;
    el.innerHTML = eps.length ? `<table><thead><tr><th>id</th><th>evaluation</th><th>setting</th><th>episode</th><th>steps</th><th>success</th><th>physical</th><th>max penetration (mm)</th><th></th></tr></thead><tbody>
      ${eps.map((e) => `<tr data-episode-id="${e.id}"><td><a href="#/episodes/${e.id}">${e.id}</a></td><td>#${e.evaluation_id} ${esc(e.meta.evaluation_kind || "")}</td><td>${e.setting}</td><td>${e.episode}</td><td>${e.n_steps}</td><td>${e.success ? "yes" : "no"}</td><td>${e.meta.physical_success == null ? "-" : e.meta.physical_success ? "yes" : "no"}</td><td>${fmt(e.meta.max_penetration_mm, 3)}</td>
        <td><a href="#/episodes/${e.id}">actions</a> · <a class="replay" href="${e.replay_url}" target="_blank" rel="noopener">replay in 3D</a></td></tr>`).join("")}</tbody></table>` : `<p class="muted">none (evaluate with record &gt; 0)</p>`;
  }

  summary();
  await Promise.all([curves(), evaluations(), episodes()]);
  every(root, REFRESH_MS, async () => {
    const before = run.status;
    try { run = await api.get(`/api/runs/${id}`); } catch { return; }
    summary();
    if (["queued", "running"].includes(run.status) || before !== run.status) await curves();
    await evaluations();
    await episodes();
  });
}

// --- one episode -------------------------------------------------------------------------------
async function episodeView(id) {
  const root = mount();
  const ep = await api.get(`/api/episodes/${id}`);
  const t = ep.trajectory;
  const dt = ep.meta.policy_dt_s || 1 / 60;
  const steps = t.action.length;
  const space = ep.meta.config.action_space;
  const shade = [];
  let start = null;
  t.disturbance_active.forEach((on, k) => {
    if (on && start === null) start = k;
    if (!on && start !== null) { shade.push([start * dt, k * dt]); start = null; }
  });
  if (start !== null) shade.push([start * dt, steps * dt]);
  // Joint position control: the policy's target q_desired as recorded (version 2); recordings made before it
  // (version 1, delta targets only) give it as q + 0.05 rad * action.
  const jp = space === "joint_position";
  const jointTitle = !jp ? "actions" : t.q_target ? "desired joint positions q_desired (the policy's targets)" : "desired joint positions: q + 0.05 rad · action";
  const penetration = ep.meta.max_penetration_mm;
  root.innerHTML = `
    <h1>Episode ${id}</h1>
    <div class="card"><dl class="kv">
      <dt>run</dt><dd><a href="#/runs/${ep.run_id}">run ${ep.run_id}</a>, evaluation #${ep.evaluation_id} (${esc(ep.meta.evaluation_kind || "")}, setting ${ep.setting})</dd>
      <dt>outcome</dt><dd>${ep.success ? "inserted" : "not inserted"} after ${ep.n_steps} steps (${(ep.n_steps * dt).toFixed(2)} s)</dd>
      <dt>physical</dt><dd id="ep-physical">${ep.meta.physical_success === undefined || ep.meta.physical_success === null ? "not recorded" : ep.meta.physical_success ? "yes" : "no"}${penetration === undefined || penetration === null ? "" : `; deepest contact penetration ${fmt(penetration, 3)} mm`}</dd>
      <dt>action space</dt><dd>${esc(space)}${jp && ep.meta.config.joint_target ? ` (${esc(ep.meta.config.joint_target)} targets)` : ""}</dd>
      <dt>replay</dt><dd><a class="replay" href="${ep.replay_url}" target="_blank" rel="noopener">replay in 3D</a></dd>
    </dl></div>
    <div class="charts">
      <div class="chart card"><h3>${jointTitle} (peg arm)</h3><div id="ep-actions-0"></div></div>
      <div class="chart card"><h3>${jointTitle} (hole arm)</h3><div id="ep-actions-1"></div></div>
      <div class="chart card"><h3>goal distance (mm)${shade.length ? ", disturbance shaded" : ""}</h3><div id="ep-distance"></div></div>
    </div>`;
  const per = t.action[0] ? t.action[0].length / 2 : 0;
  for (const arm of [0, 1]) {
    const series = [];
    for (let j = 0; j < per; j++) {
      const value = !jp ? (a, k) => a[arm * per + j] : t.q_target ? (a, k) => t.q_target[k][arm][j] : (a, k) => t.q[k][arm][j] + 0.05 * a[arm * per + j];
      const points = t.action.map((a, k) => [k * dt, value(a, k)]);
      series.push({ label: `${jp ? "q_des" : "a"}${j + 1}`, points });
    }
    lineChart(root.querySelector(`#ep-actions-${arm}`), `episode-actions-${arm}`, { xLabel: "time (s)", yLabel: jp ? "rad" : "action", series, shade });
  }
  lineChart(root.querySelector("#ep-distance"), "episode-distance", { xLabel: "time (s)", yLabel: "mm", shade,
    series: [{ label: "goal distance", points: t.goal_distance_mm.map((d, k) => [k * dt, d]) }] });
}

// --- compare -------------------------------------------------------------------------------------
async function compareView() {
  const root = mount();
  const p = params();
  const ids = (p.get("ids") || "").split(",").filter(Boolean).map(Number);
  const mode = p.get("mode") || "overlay";
  const x = p.get("x") || "env_steps";
  const name = p.get("name") || "eval/success_rate";
  root.innerHTML = `
    <h1>Compare</h1>
    <div class="filters">
      <label>runs (ids) <input id="cmp-ids" value="${ids.join(",")}" placeholder="1,2,3"></label>
      <label>view <select id="cmp-mode"><option value="overlay">overlay</option><option value="grouped">grouped: action space × clearance, mean ± std over seeds</option></select></label>
      <label>x-axis <select id="cmp-x"><option value="env_steps">env steps</option><option value="epoch">epochs</option></select></label>
      <label>series <input id="cmp-name" value="${esc(name)}"></label>
      <button id="cmp-go">Show</button>
    </div>
    <div class="card"><div id="compare-chart"></div></div><div id="compare-legend" class="muted"></div>`;
  root.querySelector("#cmp-mode").value = mode;
  root.querySelector("#cmp-x").value = x;
  root.querySelector("#cmp-go").onclick = () => {
    location.hash = `#/compare${query({ ids: root.querySelector("#cmp-ids").value.replace(/\s/g, ""), mode: root.querySelector("#cmp-mode").value, x: root.querySelector("#cmp-x").value, name: root.querySelector("#cmp-name").value })}`;
  };
  if (!ids.length) { root.querySelector("#compare-chart").innerHTML = `<p class="muted">Select runs in the Runs table, or type their ids.</p>`; return; }
  async function draw() {
    const runs = await Promise.all(ids.map((id) => api.get(`/api/runs/${id}`)));
    const series = await Promise.all(ids.map((id) => api.get(`/api/runs/${id}/metrics${query({ name, max_points: 500, x })}`).catch(() => ({ points: [] }))));
    const el = root.querySelector("#compare-chart");
    if (!el) return;
    const xLabel = x === "epoch" ? "epoch" : "env steps";
    if (mode === "grouped") {
      const groups = new Map();
      runs.forEach((r, i) => {
        const key = `${r.action_space} · ${r.clearance_mm} mm`;
        if (!groups.has(key)) groups.set(key, []);
        groups.get(key).push(series[i].points.map((pt) => [pt.x, pt.value]));
      });
      const top = Math.max(0, ...[...groups.values()].flat().filter((sr) => sr.length).map((sr) => sr[sr.length - 1][0]));
      const grid = linspace(top, 100);
      const aligned = [...groups.entries()].map(([label, list]) => ({ label: `${label} (${list.length} runs)`, ...meanStd(list, grid) }));
      lineChart(el, "compare", { xLabel, yLabel: name, bands: aligned, yRange: name.includes("success") ? [0, 1] : null });
      root.querySelector("#compare-legend").textContent = `${aligned.length} group(s); band = mean ± std over the group's runs`;
    } else {
      lineChart(el, "compare", { xLabel, yLabel: name, yRange: name.includes("success") ? [0, 1] : null,
        series: runs.map((r, i) => ({ label: `#${r.id} ${r.name}`, points: series[i].points.map((pt) => [pt.x, pt.value]) })) });
      root.querySelector("#compare-legend").textContent = `${runs.length} run(s)`;
    }
  }
  await draw();
  every(root, REFRESH_MS * 2, () => draw().catch(() => {}));
}

// meanStd on another grid -> values at the points of `grid` (null outside its range)
function resample(ms, grid) {
  const at = (arr, gx) => {
    const xs = ms.x;
    if (!xs.length || gx < xs[0] || gx > xs[xs.length - 1]) return null;
    let j = 0;
    while (j < xs.length - 1 && xs[j + 1] < gx) j++;
    const a = arr[j], b = arr[Math.min(j + 1, xs.length - 1)];
    if (a === null || b === null) return a ?? b;
    const x0 = xs[j], x1 = xs[Math.min(j + 1, xs.length - 1)];
    return x1 === x0 ? a : a + ((b - a) * (gx - x0)) / (x1 - x0);
  };
  return { mean: grid.map((g) => at(ms.mean, g)), std: grid.map((g) => at(ms.std, g)) };
}

// --- sweeps --------------------------------------------------------------------------------------
async function sweepsView() {
  const root = mount();
  root.innerHTML = `<h1>Sweeps</h1><div class="filters"><label>sweep id <input id="sweep-id" type="number" min="1"></label><button id="sweep-go">Open</button></div>
    <p class="muted">Create one under <a href="#/submit">Submit</a>; a sweep's runs are also in the Runs table.</p>`;
  root.querySelector("#sweep-go").onclick = () => { location.hash = `#/sweeps/${root.querySelector("#sweep-id").value}`; };
}

async function sweepView(id) {
  const root = mount();
  const sweep = await api.get(`/api/sweeps/${id}`);
  root.innerHTML = `
    <h1>Sweep ${id}${sweep.name ? `: ${esc(sweep.name)}` : ""}</h1>
    <div class="card"><dl class="kv"><dt>base</dt><dd><code>${esc(JSON.stringify(sweep.base))}</code></dd>
      <dt>grid</dt><dd><code>${esc(JSON.stringify(sweep.grid))}</code></dd>
      <dt>runs</dt><dd id="sweep-counts"></dd></dl></div>
    <div class="filters"><label>x-axis <select id="sw-x"><option value="env_steps">env steps</option><option value="epoch">epochs</option></select></label></div>
    <div class="card"><h3>evaluation success rate, mean ± std over seeds</h3><div id="sweep-chart"></div></div>
    <table id="sweep-runs"><thead><tr><th>id</th><th>name</th><th>status</th><th>progress</th><th>success</th></tr></thead><tbody></tbody></table>`;
  root.querySelector("#sw-x").onchange = () => draw();
  async function draw() {
    const [s, runs, curves] = await Promise.all([
      api.get(`/api/sweeps/${id}`), api.get(`/api/runs${query({ sweep: id, limit: 500, sort: "id" })}`),
      api.get(`/api/sweeps/${id}/curves${query({ name: "eval/success_rate", x: root.querySelector("#sw-x").value, points: 100 })}`),
    ]);
    if (!root.querySelector("#sweep-runs")) return;
    root.querySelector("#sweep-counts").textContent = Object.entries(s.status_counts).map(([k, v]) => `${v} ${k}`).join(", ");
    root.querySelector("#sweep-runs tbody").innerHTML = runs.items.map((r) => `<tr><td><a href="#/runs/${r.id}">${r.id}</a></td><td>${esc(r.name)}</td><td>${statusBadge(r.status)}</td><td>${progressBar(r.progress)}</td><td>${fmt(r.latest_success_rate)}</td></tr>`).join("");
    const groups = curves.groups.filter((g) => g.x.length);
    const el = root.querySelector("#sweep-chart");
    if (!groups.length) { el.innerHTML = `<p class="muted">no evaluations yet</p>`; return; }
    const grid = groups.reduce((a, b) => (b.x[b.x.length - 1] > a.x[a.x.length - 1] ? b : a)).x;
    const bands = groups.map((g) => ({ label: Object.values(g.group).join(" · ") || "all", x: grid, ...resample({ x: g.x, mean: g.mean, std: g.std }, grid) }));
    lineChart(el, "sweep", { xLabel: root.querySelector("#sw-x").value, yLabel: "success rate", yRange: [0, 1], bands });
  }
  await draw();
  every(root, REFRESH_MS * 2, () => draw().catch(() => {}));
}

// --- submit --------------------------------------------------------------------------------------
async function submitView() {
  const root = mount();
  const run = params().get("run") || "";
  const m = await loadMeta();
  root.innerHTML = `
    <h1>Submit</h1>
    <h2>Training run</h2>
    <form id="run-form" class="card grid" novalidate>
      <label>action space <select name="action_space">${options(m.action_spaces)}</select></label>
      <label>clearance (mm) <input name="clearance_mm" type="number" step="any" value="2"></label>
      <label>seed <input name="seed" type="number" value="0"></label>
      <label>preset <select name="preset">${options(m.presets, "fast")}</select></label>
      <label>total env steps (blank: preset's) <input name="total_timesteps" type="number"></label>
      <label>initial offset <input name="initial_offset" type="number" step="any" value="0.1"></label>
      <label>cartesian orientation <select name="cartesian_orientation">${options(m.cartesian_orientations, "action")}</select></label>
      <label>priority <input name="priority" type="number" value="0"></label>
      <div><button type="submit">Queue run</button><div class="form-error error"></div></div>
    </form>
    <h2>Evaluation</h2>
    <form id="eval-form" class="card grid" novalidate>
      <label>run id <input name="run_id" type="number" value="${esc(run)}"></label>
      <label>kind <select name="kind">${options(m.evaluation_kinds)}</select></label>
      <label>settings (N or mm, comma-separated) <input name="settings" placeholder="5,10,20"></label>
      <label>episodes per setting <input name="episodes" type="number" value="10"></label>
      <label>seed <input name="seed" type="number" value="0"></label>
      <label>record (first N episodes) <input name="record" type="number" value="1"></label>
      <div><button type="submit">Queue evaluation</button><div class="form-error error"></div></div>
    </form>
    <h2>Sweep</h2>
    <form id="sweep-form" class="card" novalidate>
      <label>name <input name="name" placeholder="optional"></label>
      <label>base (JSON) <textarea name="base" rows="2">{"preset": "fast", "clearance_mm": 2}</textarea></label>
      <label>grid (JSON) <textarea name="grid" rows="2">{"action_space": ["joint_position", "cartesian_impedance", "variable_impedance"], "seed": [0, 1]}</textarea></label>
      <div><button type="submit">Queue sweep</button><div class="form-error error"></div></div>
    </form>`;
  for (const f of root.querySelectorAll("form")) fieldErrorSpans(f);

  const runForm = root.querySelector("#run-form");
  runForm.onsubmit = async (ev) => {
    ev.preventDefault();
    const f = Object.fromEntries(new FormData(runForm));
    const body = { action_space: f.action_space, clearance_mm: num(f.clearance_mm), seed: num(f.seed), preset: f.preset,
      total_timesteps: num(f.total_timesteps), initial_offset: num(f.initial_offset), cartesian_orientation: f.cartesian_orientation, priority: num(f.priority) };
    try { const r = await api.post("/api/runs", body); location.hash = `#/runs/${r.id}`; } catch (err) { showFieldErrors(runForm, err); }
  };
  const evalForm = root.querySelector("#eval-form");
  evalForm.onsubmit = async (ev) => {
    ev.preventDefault();
    const f = Object.fromEntries(new FormData(evalForm));
    const body = { kind: f.kind, episodes: num(f.episodes), seed: num(f.seed), record: num(f.record),
      settings: f.settings.trim() ? f.settings.split(",").map((v) => Number(v.trim())) : [] };
    try { await api.post(`/api/runs/${num(f.run_id)}/evaluations`, body); location.hash = `#/runs/${num(f.run_id)}`; } catch (err) { showFieldErrors(evalForm, err); }
  };
  const sweepForm = root.querySelector("#sweep-form");
  sweepForm.onsubmit = async (ev) => {
    ev.preventDefault();
    const f = Object.fromEntries(new FormData(sweepForm));
    let body;
    try { body = { name: f.name || undefined, base: JSON.parse(f.base), grid: JSON.parse(f.grid) }; } catch (err) { showFieldErrors(sweepForm, `invalid JSON: ${err.message}`); return; }
    try { const s = await api.post("/api/sweeps", body); location.hash = `#/sweeps/${s.id}`; } catch (err) { showFieldErrors(sweepForm, err); }
  };
}

route();
