// One run: its summary, curves, evaluations and recorded episodes; refreshed while shown.
import { api, query } from "/js/api.js";
import { lineChart } from "/js/charts.js";
import { duration, fmt, progressBar, statusBadge, when } from "/js/format.js";
import { html } from "/js/html.js";
import { axisOptions, loadMeta } from "/js/meta.js";
import { REFRESH_MS, every, showError, stop } from "/js/view.js";

const RUN_CURVES = [
  ["eval/physical_success_rate", "evaluation physical success (the service's success)", [0, 1]],
  ["eval/success_rate", "evaluation: inserted at the end", [0, 1]],
  ["train/episode_success", "training episode success", [0, 1]],
  ["train/episode_length", "training episode length (steps)", null],
  ["train/final_goal_distance_mm", "training episode final goal distance (mm)", null],
];

// The mean of each point's value and the window - 1 before it (fewer at the start): a rolling rate.
export function rollingMean(points, window) {
  let sum = 0;
  return points.map(([x, v], i) => {
    sum += v;
    if (i >= window) sum -= points[i - window][1];
    return [x, sum / Math.min(i + 1, window)];
  });
}

const show = (v) => (v === null || v === undefined ? "–" : typeof v === "object" ? JSON.stringify(v) : String(v));

// The run's options and the preset's values in effect; what differs from its default is marked, with the default.
export function configTable(c) {
  const changed = new Set(c.changed);
  const row = (key, value, fallback) => html`<tr class="${changed.has(key) ? "changed" : ""}" data-key="${key}"><td>${key}</td>
    <td>${show(value)}</td><td class="muted">${changed.has(key) ? `default ${show(fallback)}` : ""}</td></tr>`;
  const options = Object.entries(c.config).filter(([k]) => k !== "overrides").map(([k, v]) => row(k, v, c.defaults[k]));
  const preset = Object.entries(c.preset).flatMap(([section, values]) => (values !== null && typeof values === "object"
    ? Object.entries(values).map(([k, v]) => row(`${section}.${k}`, v, c.preset_defaults[section][k]))
    : [row(section, values, c.preset_defaults[section])]));
  return html`<table class="config"><thead><tr><th>option</th><th>value</th><th></th></tr></thead><tbody>${options}
    <tr><th colspan="3">the ${c.config.preset} preset in effect (its budget and this run's overrides applied)</th></tr>${preset}</tbody></table>
    <p class="muted">marked: away from its default (the option's, or the preset's)</p>`;
}

export async function render(root, { id }) {
  const m = await loadMeta();
  let run = await api.get(`/api/runs/${id}`);
  root.innerHTML = html`
    <h1>Run ${id}: <span id="run-name">${run.name}</span></h1>
    <div class="card" id="run-summary"></div>
    <div class="filters"><label>x-axis <select id="x-axis">${axisOptions(m)}</select></label>
      <label title="training success as the rate over the last N episodes (1: each episode's 0 or 1)">smoothing <select id="smoothing">${[1, 10, 50, 100, 200].map((n) => html`<option value="${n}" ${n === 50 ? "selected" : ""}>${n === 1 ? "none" : `${n} episodes`}</option>`)}</select></label></div>
    <div class="charts">${RUN_CURVES.map(([name, title], i) => html`<div class="chart card"><h3>${title}</h3><div id="curve-${i}" data-metric="${name}"></div></div>`)}</div>
    <h2>Config in effect</h2><div class="card" id="run-config"></div>
    <h2>Evaluations</h2><div id="evaluations"></div>
    <h2>Recorded episodes</h2><div id="episodes"></div>`;
  const xSel = root.querySelector("#x-axis");
  xSel.onchange = () => curves();
  const smoothSel = root.querySelector("#smoothing");
  smoothSel.onchange = () => curves();

  function summary() {
    const r = run;
    const result = r.result || {};
    root.querySelector("#run-summary").innerHTML = html`
      <dl class="kv">
        <dt>status</dt><dd>${statusBadge(r.status)} ${r.cancel_requested && r.status === "running" ? "(stopping)" : ""}</dd>
        <dt>progress</dt><dd>${progressBar(r.progress)} ${r.timesteps_done} / ${r.total_timesteps ?? "?"} env steps</dd>
        <dt>latest eval physical success</dt><dd id="latest-success">${fmt(r.latest_success_rate)}</dd>
        <dt>attempts</dt><dd>${r.attempts} of ${r.max_attempts}</dd>
        <dt>started / finished</dt><dd>${when(r.started_at)} / ${when(r.finished_at)} (${duration(r.duration_s)})</dd>
        ${result.best_success_rate !== undefined ? html`<dt>best / final physical success</dt><dd>${fmt(result.best_success_rate)} / ${fmt(result.final_success_rate)}</dd>` : ""}
        <dt>ran with</dt><dd id="run-provenance">${r.provenance ? html`<code>${r.provenance.code}</code> · Python ${r.provenance.python} · torch ${r.provenance.torch} · SB3 ${r.provenance["stable-baselines3"]} · gymnasium ${r.provenance.gymnasium} · pybullet ${r.provenance.pybullet} · ${r.provenance.host} (${r.provenance.device}, ${r.provenance.torch_threads ?? "all"} torch threads)` : "not recorded (before it ran, or before provenance was recorded)"}</dd>
      </dl>
      ${r.error ? html`<pre class="error-box" id="run-error">${r.error}</pre>` : ""}
      <p>
        ${m.unfinished_statuses.includes(r.status) ? html`<button id="cancel-run">Cancel</button>` : ""}
        ${r.status === "succeeded" || r.timesteps_done > 0 ? html`<a href="/api/runs/${id}/model" id="model-link" download>download model (SB3 zip)</a>` : ""}
        · <a href="#/submit?run=${id}">evaluate…</a> · <a href="#/submit?clone=${id}" id="clone-run">clone and edit…</a> · <a href="/api/runs/${id}/metrics?format=csv">metrics CSV</a>
      </p>`;
    const cancel = root.querySelector("#cancel-run");
    if (cancel) cancel.onclick = async () => {
      try { run = await api.post(`/api/runs/${id}/cancel`); summary(); } catch (err) { showError(root, err); }
    };
  }

  async function curves() {
    const x = xSel.value;
    await Promise.all(RUN_CURVES.map(async ([name, title, yRange], i) => {
      const el = root.querySelector(`#curve-${i}`);
      if (!el) return;
      const smooth = name === "train/episode_success" ? Number(smoothSel.value) : 1;
      let series;
      // a rolling rate needs every episode: up to 10,000 points unbucketed (the 0/1 of a bucket's last episode
      // would say nothing of the others)
      try { series = await api.get(`/api/runs/${id}/metrics${query({ name, max_points: smooth > 1 ? 10000 : 500, x })}`); } catch { return; }
      if (!series.points.length) { el.innerHTML = html`<p class="muted">no points yet</p>`; return; }
      const points = series.points.map((p) => [p.x, p.value]);
      lineChart(el, `run-${name}`, { xLabel: x === "epoch" ? "epoch" : "env steps", yLabel: smooth > 1 ? `${title}, rate over ${smooth} episodes` : title, yRange,
        series: [{ label: smooth > 1 ? `${name} (rate over the last ${smooth})` : name, points: smooth > 1 ? rollingMean(points, smooth) : points }] });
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
    if (!evals.length) { el.innerHTML = html`<p class="muted">none yet</p>`; return; }
    el.innerHTML = evals.map((e) => html`
      <div class="card" data-evaluation-id="${e.id}">
        <b>#${e.id} ${e.config.kind}</b> ${statusBadge(e.status)} ${progressBar(e.progress)} ${e.episodes_done}/${e.episodes_total} episodes
        ${e.error ? html`<pre class="error-box">${e.error}</pre>` : ""}
        ${e.summary ? html`<table><thead><tr><th>setting</th><th>episodes</th><th>success</th><th title="inserted, and no contact deeper than half the clearance while inserted">physical success</th><th>mean length</th><th>mean first success</th><th>mean EE offset (mm)</th><th>max penetration (mm)</th></tr></thead><tbody>
          ${e.summary.map((s) => html`<tr><td>${s.setting}</td><td>${s.episodes}</td><td>${fmt(s.success_rate)}</td><td>${fmt(s.physical_success_rate)}</td><td>${fmt(s.mean_episode_length, 0)}</td><td>${fmt(s.mean_first_success_step, 0)}</td><td>${fmt(s.mean_ee_offset_mm, 1)}</td><td>${fmt(s.max_penetration_mm, 3)}</td></tr>`)}
        </tbody></table>
        <details class="evaluation-episodes" data-evaluation-id="${e.id}"><summary>every episode</summary><div class="episode-rows"></div></details>${e.summary.length > 1 ? html`<div class="charts"><div class="chart" id="eval-${e.id}-success"></div><div class="chart" id="eval-${e.id}-length"></div></div>` : html`<p class="eval-result" data-evaluation-id="${e.id}"><b>${fmt(e.summary[0].physical_success_rate ?? e.summary[0].success_rate)}</b> physical success (${fmt(e.summary[0].success_rate)} inserted) over ${e.summary[0].episodes} episodes</p>`}` : ""}
      </div>`).join("");
    for (const d of el.querySelectorAll("details.evaluation-episodes")) {
      d.addEventListener("toggle", async () => {
        if (d.open) openEpisodeLists.add(d.dataset.evaluationId); else openEpisodeLists.delete(d.dataset.evaluationId);
        if (!d.open || d.dataset.loaded) return;
        const full = await api.get(`/api/evaluations/${d.dataset.evaluationId}`);
        d.dataset.loaded = "1";
        d.querySelector(".episode-rows").innerHTML = html`<table><thead><tr><th>setting</th><th>episode</th><th>seed</th><th>steps</th><th>inserted</th><th>physical</th><th>first success</th><th>final distance (mm)</th><th>max penetration (mm)</th><th>while inserted (mm)</th><th>push (N)</th><th title="over the push and the 20 steps after it, against the same start without the push">EE offset (mm)</th><th title="the same start without the push ended in a physical insertion">reference inserted</th></tr></thead><tbody>
          ${full.episodes.map((x) => html`<tr class="evaluation-episode"><td>${x.setting}</td><td>${x.episode}</td><td>${x.seed}</td><td>${x.episode_length}</td><td>${x.success ? "yes" : "no"}</td><td>${x.physical_success === null ? "-" : x.physical_success ? "yes" : "no"}</td><td>${x.first_success_step ?? "-"}</td><td>${fmt(x.final_goal_distance_mm, 1)}</td><td>${fmt(x.max_penetration_mm, 3)}</td><td>${fmt(x.max_penetration_inserted_mm, 3)}</td><td>${fmt(x.disturbance_n, 1)}</td><td>${fmt(x.ee_offset_mm, 1)}</td><td>${x.reference_success === null ? "-" : x.reference_success ? "yes" : "no"}</td></tr>`)}</tbody></table>`;
      });
      if (openEpisodeLists.has(d.dataset.evaluationId)) d.open = true;
    }
    for (const e of evals) {
      if (!e.summary || e.summary.length < 2) continue; // one setting is its numbers, not a chart
      const unit = e.config.kind === "disturbance" ? "force (N)" : e.config.kind === "disturbance_recovery" ? "largest force (N)" : e.config.kind === "peg_offset" ? "peg offset (mm)" : "setting";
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
    el.innerHTML = eps.length ? html`<table><thead><tr><th>id</th><th>evaluation</th><th>setting</th><th>episode</th><th>steps</th><th>success</th><th>physical</th><th>max penetration (mm)</th><th></th></tr></thead><tbody>
      ${eps.map((e) => html`<tr data-episode-id="${e.id}"><td><a href="#/episodes/${e.id}">${e.id}</a></td><td>#${e.evaluation_id} ${e.meta.evaluation_kind || ""}</td><td>${e.setting}</td><td>${e.episode}</td><td>${e.n_steps}</td><td>${e.success ? "yes" : "no"}</td><td>${e.meta.physical_success == null ? "-" : e.meta.physical_success ? "yes" : "no"}</td><td>${fmt(e.meta.max_penetration_mm, 3)}</td>
        <td><a href="#/episodes/${e.id}">actions</a> · <a class="replay" href="${e.replay_url}" target="_blank" rel="noopener">replay in 3D</a></td></tr>`)}</tbody></table>` : html`<p class="muted">none (evaluate with record &gt; 0)</p>`;
  }

  summary();
  api.get(`/api/runs/${id}/config`).then((c) => {
    const el = root.querySelector("#run-config");
    if (el) el.innerHTML = configTable(c);
  }).catch((err) => showError(root, err));
  await Promise.all([curves(), evaluations(), episodes()]);
  every(root, REFRESH_MS, async () => {
    const before = run.status;
    try { run = await api.get(`/api/runs/${id}`); } catch { return; }
    summary();
    if (m.unfinished_statuses.includes(run.status) || before !== run.status) await curves();
    await evaluations();
    await episodes();
  });
  return () => stop(root);
}
