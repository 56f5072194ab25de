// One study's report: the paper's five panels drawn like its figures, each with the paper's claims and the
// verdicts computed from the data (GET /api/studies/{id}/report), filling in live as runs and evaluations end.
import { api } from "/js/api.js";
import { barChart, chartsPng, download, lineChart, resample } from "/js/charts.js";
import { fmt, progressBar, when } from "/js/format.js";
import { html } from "/js/html.js";
import { REFRESH_MS, every, stop } from "/js/view.js";

const SHORT = { joint_position: "JP", cartesian_impedance: "CI", variable_impedance: "VCI" };
const ORDER = ["learning", "disturbance", "peg_offset", "q_desired", "transfer"];
const runLinks = (ids) => html`${ids.map((id, i) => html`${i ? " " : ""}<a href="#/runs/${id}">${id}</a>`)}`;
const counts = (c) => Object.entries(c).map(([k, v]) => `${v} ${k}`).join(", ") || "none";
const ci = (c, d = 2) => (c ? `(${fmt(c[0], d)}–${fmt(c[1], d)})` : "");
// mean ± std over runs; one run has no spread to show
const meanStd = (m, s) => (m === null || m === undefined ? "–" : s === null || s === undefined ? `${fmt(m)} (one run)` : `${fmt(m)} ± ${fmt(s)}`);
const binLabel = (b) => (b.hi_mm === null ? `≥${b.lo_mm}` : `${b.lo_mm}-${b.hi_mm}`);
// how many of a group's runs its curve holds: "2 seeds", or "1 of 2 seeds" while the others have no evaluation
const seedsLabel = (g) => {
  const n = g.runs.filter((r) => r.last !== null && r.last !== undefined).length, total = g.run_ids.length;
  return n === total ? `${n} seed${n === 1 ? "" : "s"}` : `${n} of ${total} seeds`;
};
const clearances = (items) => [...new Set(items.map((g) => g.clearance_mm))].sort((a, b) => b - a);

function claimsHtml(panel) {
  return html`<ul class="claims">${panel.claims.map((c) => html`<li><span class="verdict ${c.verdict}">${c.verdict}</span> ${c.claim}<br><span class="muted">${c.why}</span></li>`)}</ul>
    ${panel.missing.length ? html`<details class="muted"><summary>waiting for ${panel.missing.length}</summary><ul>${panel.missing.map((m) => html`<li>${m}</li>`)}</ul></details>` : ""}
    ${panel.note ? html`<p class="note">${panel.note}</p>` : ""}
    ${panel.data.models?.length ? html`<p class="models muted">evaluated models: ${panel.data.models.map((m) => `run ${m.run_id} ${m.used ?? "(known when its evaluation ends)"}${m.epoch != null ? ` (epoch ${m.epoch}, ${m.env_steps} env steps)` : ""}${m.untrained ? " untrained" : ""}`).join("; ")}</p>` : ""}`;
}

function chartBox(id, title) {
  return html`<div class="chart"><h3>${title}</h3><div id="${id}"></div></div>`;
}

function drawLearning(el, panel, xAxis) {
  const groups = panel.data.groups;
  const cls = clearances(groups);
  el.querySelector(".panel-charts").innerHTML = html`${cls.map((c) => chartBox(`study-learning-${c}`, `${c} mm clearance`))}`;
  for (const c of cls) {
    const mine = groups.filter((g) => g.clearance_mm === c && g[xAxis].x.length);
    const box = el.querySelector(`[id="study-learning-${c}"]`);
    if (!mine.length) { box.innerHTML = html`<p class="muted">no evaluations yet</p>`; continue; }
    const grid = mine.reduce((a, b) => (b[xAxis].x[b[xAxis].x.length - 1] > a[xAxis].x[a[xAxis].x.length - 1] ? b : a))[xAxis].x;
    const bands = mine.map((g) => ({ label: `${SHORT[g.action_space] ?? g.action_space} (${seedsLabel(g)})`, x: grid, ...resample(g[xAxis], grid) }));
    lineChart(box, `study-learning-${c}`, { xLabel: xAxis === "epoch" ? "epochs" : "env steps", yLabel: "physical success", yRange: [0, 1], bands });
  }
  el.querySelector(".panel-table").innerHTML = html`<table><thead><tr><th>action space</th><th>clearance</th><th>last evaluation, mean ± std over runs</th><th title="interquartile mean over runs, 95% stratified bootstrap interval (rliable)">IQM (95%)</th><th>last ${panel.data.converge_k} evaluations pooled (95%)</th><th title="a run converged: its last ${panel.data.converge_k} evaluations all >= ${panel.data.converged_at}">converged runs</th><th>env steps trained</th><th>runs</th></tr></thead><tbody>
    ${groups.map((g) => html`<tr><td>${g.action_space}</td><td>${g.clearance_mm} mm</td><td>${meanStd(g.final.mean, g.final.std)}</td><td>${fmt(g.final.iqm)} ${ci(g.final.iqm_ci)}</td><td>${fmt(g.final.last_k)} ${ci(g.final.last_k_ci)} of ${g.final.last_k_episodes}</td><td>${g.final.converged_runs} of ${g.final.n_runs}</td><td>${g.runs.map((r) => r.env_steps).join(", ")}</td><td>${runLinks(g.run_ids)}</td></tr>`)}</tbody></table>`;
}

function drawDisturbance(el, panel) {
  const groups = panel.data.groups;
  const cls = clearances(groups);
  el.querySelector(".panel-charts").innerHTML = cls.length ? html`${cls.map((c) => chartBox(`study-disturbance-${c}`, `${c} mm clearance`))}` : html`<p class="muted">no disturbance episodes yet</p>`;
  const edges = panel.data.edges_mm;
  // bin centres; the open last bin is drawn one bin width past the last edge
  const centers = edges.map((e, i) => (i + 1 < edges.length ? (e + edges[i + 1]) / 2 : e + (e - edges[i - 1]) / 2));
  for (const c of cls) {
    const mine = groups.filter((g) => g.clearance_mm === c);
    const bands = mine.map((g) => ({ label: SHORT[g.action_space] ?? g.action_space, x: centers,
      mean: g.bins.map((b) => b.mean_duration), lo: g.bins.map((b) => b.mean_duration_ci?.[0] ?? null), hi: g.bins.map((b) => b.mean_duration_ci?.[1] ?? null) }));
    lineChart(el.querySelector(`[id="study-disturbance-${c}"]`), `study-disturbance-${c}`, { xLabel: "end-effector offset, mm (bin centre; band: 95% interval)", yLabel: "episode duration, steps", bands });
  }
  el.querySelector(".panel-table").innerHTML = html`<table><thead><tr><th>action space</th><th>clearance</th><th>episodes</th><th>inserted (95%)</th><th title="the same starts without the push">reference inserted</th><th title="of the starts whose reference inserted">recovered (95%)</th><th>duration, mean (95%)</th><th>per bin (mm: mean, n)</th><th>runs</th></tr></thead><tbody>
    ${groups.map((g) => html`<tr><td>${g.action_space}</td><td>${g.clearance_mm} mm</td><td>${g.episodes}</td><td>${fmt(g.inserted)} ${ci(g.inserted_ci)}</td><td>${g.reference_known ? fmt(g.reference_inserted) : "not stored"}</td><td>${g.reference_known ? html`${fmt(g.recovered)} ${ci(g.recovered_ci)} of ${g.recovered_of}` : "-"}</td><td>${fmt(g.mean_duration, 1)} ${ci(g.mean_duration_ci, 1)}</td>
      <td class="wrap">${g.bins.filter((b) => b.episodes).map((b) => `${binLabel(b)}: ${fmt(b.mean_duration, 0)} (${b.episodes})`).join(", ")}</td><td>${runLinks(g.run_ids)}</td></tr>`)}</tbody></table>`;
}

function drawPegOffset(el, panel) {
  const points = panel.data.points;
  const cls = clearances(points);
  el.querySelector(".panel-charts").innerHTML = cls.length ? html`${cls.map((c) => chartBox(`study-peg_offset-${c}`, `${c} mm clearance`))}` : html`<p class="muted">no peg-offset episodes yet</p>`;
  for (const c of cls) {
    const mine = points.filter((p) => p.clearance_mm === c);
    const xs = [...new Set(mine.map((p) => p.offset_mm))].sort((a, b) => a - b);
    const spaces = [...new Set(mine.map((p) => p.action_space))];
    const bands = spaces.map((s) => {
      const at = (x) => mine.find((p) => p.action_space === s && p.offset_mm === x);
      return { label: SHORT[s] ?? s, x: xs, mean: xs.map((x) => at(x)?.success ?? null),
        lo: xs.map((x) => at(x)?.success_ci?.[0] ?? null), hi: xs.map((x) => at(x)?.success_ci?.[1] ?? null) };
    });
    lineChart(el.querySelector(`[id="study-peg_offset-${c}"]`), `study-peg_offset-${c}`, { xLabel: "peg offset, mm (band: Wilson 95% interval)", yLabel: "physical success", yRange: [0, 1], bands });
  }
  el.querySelector(".panel-table").innerHTML = html`<table><thead><tr><th>action space</th><th>clearance</th><th>offset</th><th>success, episodes pooled (95%)</th><th>mean ± std over runs</th><th>runs</th></tr></thead><tbody>
    ${points.map((p) => html`<tr><td>${p.action_space}</td><td>${p.clearance_mm} mm</td><td>${p.offset_mm} mm</td><td>${p.k}/${p.n} = ${fmt(p.success)} ${ci(p.success_ci)}</td><td>${meanStd(p.mean_success, p.std_success)}</td><td>${runLinks(p.run_ids)}</td></tr>`)}</tbody></table>`;
}

function drawQDesired(el, panel) {
  const d = panel.data;
  if (!d.arms) { el.querySelector(".panel-charts").innerHTML = html`<p class="muted">no recorded disturbance episode of a joint-position run yet</p>`; el.querySelector(".panel-table").innerHTML = ""; return; }
  el.querySelector(".panel-charts").innerHTML = html`${d.arms.map((a) => chartBox(`study-q_desired-${a.arm}`, `arm ${a.arm} (${a.arm === 0 ? "peg" : "hole"})`))}`;
  for (const a of d.arms) {
    const series = a.joints.map((values, j) => ({ label: `q${j + 1}`, points: values.map((v, k) => [d.steps[k], v]) }));
    const ref = (d.reference || []).find((r) => r.arm === a.arm);  // the same start without the push, dashed
    if (ref) ref.joints.forEach((values, j) => series.push({ label: `q${j + 1} ref`, color: j, dash: [4, 4], points: values.map((v, k) => [k + 1, v]) }));
    lineChart(el.querySelector(`[id="study-q_desired-${a.arm}"]`), `study-q_desired-${a.arm}`, { xLabel: "step", yLabel: "q_desired, rad", series, shade: d.window ? [d.window] : [] });
  }
  el.querySelector(".panel-table").innerHTML = html`<p class="muted">run <a href="#/runs/${d.run_id}">${d.run_id}</a>, evaluation ${d.evaluation_id}, episode <a href="#/episodes/${d.episode_id}">${d.episode_id}</a> (3D replay there);
    ${d.reference ? "dashed: the same start without the push; " : ""}push ${fmt(d.disturbance_n, 1)} N during steps ${d.window ? `${d.window[0] + 1}-${d.window[1]}` : "–"} (shaded)${d.reaction ? html`; within ${d.reaction.steps} steps of the push q_desired departs from the undisturbed reference's by ${fmt(d.reaction.departure_rad, 4)} rad, against the reference's own largest step of ${fmt(d.reaction.reference_variation_rad, 4)} rad` : ""}</p>`;
}

function drawTransfer(el, panel) {
  const bars = panel.data.bars;
  el.querySelector(".panel-charts").innerHTML = html`${chartBox("study-transfer", "simulation, real_safe profile, 5% start deviation")}`;
  barChart(el.querySelector("#study-transfer"), "study-transfer", { yLabel: "physical success (whisker: Wilson 95%)", yRange: [0, 1],
    bars: bars.map((b) => ({ label: SHORT[b.action_space] ?? b.action_space, mean: b.success, lo: b.success_ci?.[0], hi: b.success_ci?.[1] })) });
  el.querySelector(".panel-table").innerHTML = html`<table><thead><tr><th>action space</th><th>success, episodes pooled (95%)</th><th>mean ± std over runs</th><th>runs</th></tr></thead><tbody>
    ${bars.map((b) => html`<tr><td>${b.action_space}</td><td>${b.k}/${b.n} = ${fmt(b.success)} ${ci(b.success_ci)}</td><td>${meanStd(b.mean_success, b.std_success)}</td><td>${runLinks(b.run_ids)}</td></tr>`)}</tbody></table>`;
}

const DRAW = { learning: drawLearning, disturbance: drawDisturbance, peg_offset: drawPegOffset, q_desired: drawQDesired, transfer: drawTransfer };

export async function render(root, { id }) {
  let scope = "";  // "": every run of the study; else one clearance (GET .../report?clearance_mm=)
  const reportUrl = () => `/api/studies/${id}/report${scope ? `?clearance_mm=${scope}` : ""}`;
  let report = await api.get(reportUrl());
  const s = report.study;
  const clearances = s.spec.grid?.clearance_mm ?? [];
  root.innerHTML = html`<h1>Study ${id}${s.name ? `: ${s.name}` : ""} <span class="muted">(${s.definition})</span></h1>
    <div class="card"><dl class="kv"><dt>status</dt><dd id="study-status"></dd><dt>progress</dt><dd id="study-progress"></dd>
      <dt>runs</dt><dd id="study-runs"></dd><dt>evaluations</dt><dd id="study-evals"></dd><dt>definition</dt><dd class="muted">${s.spec.description}</dd>
      <dt>report of</dt><dd><select id="study-scope" title="judge a finished part of the study while the rest trains: a claim about another clearance is not judged">
        <option value="">every run</option>${clearances.length > 1 ? clearances.map((c) => html`<option value="${c}">the ${c} mm runs</option>`) : ""}</select></dd></dl>
      <p><button id="study-cancel" class="secondary">Cancel study</button></p></div>
    ${ORDER.map((name) => html`<section class="card panel" data-panel="${name}"><h2><span class="title"></span> <span class="verdict"></span></h2>
      <div class="panel-claims"></div>
      ${name === "learning" ? html`<div class="filters"><label>x-axis <select class="x-axis"><option value="env_steps">env steps</option><option value="epoch">epochs</option></select></label></div>` : ""}
      <div class="charts panel-charts"></div><div class="panel-table"></div>
      <p><button class="secondary png">PNG</button> <a class="csv" href="/api/studies/${id}/report/${name}.csv" download>CSV</a></p></section>`)}
    <footer class="card muted" id="study-provenance"></footer>`;
  root.querySelector("#study-cancel").onclick = async () => {
    if (!confirm("Cancel every unfinished job of this study?")) return;
    await api.post(`/api/studies/${id}/cancel`);
    report = await api.get(reportUrl());
    draw();
  };
  root.querySelector("#study-scope").onchange = async (e) => {
    scope = e.target.value;
    report = await api.get(reportUrl());
    draw();
  };
  for (const sec of root.querySelectorAll("section.panel")) {
    sec.querySelector(".png").onclick = () => download(chartsPng(sec.querySelector(".panel-charts"), sec.querySelector(".title").textContent), `study${id}_${sec.dataset.panel}.png`);
  }
  const xSel = root.querySelector(".x-axis");
  xSel.onchange = () => DRAW.learning(root.querySelector('[data-panel="learning"]'), report.panels.learning, xSel.value);

  function draw() {
    const st = report.study;
    root.querySelector("#study-status").textContent = st.status;
    root.querySelector("#study-progress").innerHTML = html`${progressBar(st.progress)} ${(100 * st.progress).toFixed(0)}% (${st.jobs_finished} of ${st.jobs_total} jobs finished)`;
    root.querySelector("#study-runs").textContent = counts(st.runs);
    root.querySelector("#study-evals").textContent = `${counts(st.evaluations)} (${st.evaluations_planned} planned)`;
    root.querySelector("#study-cancel").disabled = st.status === "finished" || st.status === "cancelled";
    for (const name of ORDER) {
      const panel = report.panels[name];
      const sec = root.querySelector(`[data-panel="${name}"]`);
      sec.querySelector(".title").textContent = panel.title;
      const v = sec.querySelector("h2 .verdict");
      v.className = `verdict ${panel.verdict}`; v.textContent = panel.verdict;
      sec.querySelector(".panel-claims").innerHTML = claimsHtml(panel);
      sec.querySelector(".csv").href = panel.csv_url;
      if (name === "learning") DRAW.learning(sec, panel, xSel.value); else DRAW[name](sec, panel);
    }
    const p = report.provenance;
    root.querySelector("#study-provenance").innerHTML = html`Provenance: code ${Object.entries(p.code).map(([k, v]) => `${k} (${v} jobs)`).join(", ") || "–"};
      ${["python", "torch", "stable_baselines3", "gymnasium", "pybullet", "numpy"].filter((k) => p[k]).map((k) => `${k} ${p[k].join("/")}`).join(", ")}; hosts ${(p.hosts || []).join(", ") || "–"}. Report of ${scope ? `the ${scope} mm runs (${report.scope.run_ids.length})` : "every run"}, made ${when(report.generated_at)}.`;
  }
  draw();
  every(root, REFRESH_MS * 3, async () => {
    if (report.study.status === "finished" || report.study.status === "cancelled") return;
    report = await api.get(reportUrl());
    if (root.isConnected) draw();
  });
  return () => stop(root);
}
