// One sweep: its runs and its curves (mean ± std over seeds per group).
import { api, query } from "/js/api.js";
import { lineChart, resample } from "/js/charts.js";
import { fmt, progressBar, statusBadge } from "/js/format.js";
import { html } from "/js/html.js";
import { axisOptions, loadMeta } from "/js/meta.js";
import { REFRESH_MS, every, stop } from "/js/view.js";

// What the chart can plot: the service's success (inserted within the penetration bound: the runs table's
// "success") or the share inserted at the end.
const SWEEP_SERIES = [
  ["eval/physical_success_rate", "evaluation physical success (the service's success)"],
  ["eval/success_rate", "evaluation: inserted at the end"],
];

export async function render(root, { id }) {
  const m = await loadMeta();
  const sweep = await api.get(`/api/sweeps/${id}`);
  root.innerHTML = html`
    <h1>Sweep ${id}${sweep.name ? `: ${sweep.name}` : ""}</h1>
    <div class="card"><dl class="kv"><dt>base</dt><dd><code>${JSON.stringify(sweep.base)}</code></dd>
      <dt>grid</dt><dd><code>${JSON.stringify(sweep.grid)}</code></dd>
      <dt>runs</dt><dd id="sweep-counts"></dd></dl></div>
    <div class="filters"><label>x-axis <select id="sw-x">${axisOptions(m)}</select></label>
      <label>series <select id="sw-metric">${SWEEP_SERIES.map(([name, title]) => html`<option value="${name}">${title}</option>`)}</select></label></div>
    <div class="card"><h3 id="sweep-chart-title"></h3><div id="sweep-chart"></div></div>
    <table id="sweep-runs"><thead><tr><th>id</th><th>name</th><th>status</th><th>progress</th><th title="the latest evaluation's physical success">success</th></tr></thead><tbody></tbody></table>`;
  root.querySelector("#sw-x").onchange = () => draw();
  root.querySelector("#sw-metric").onchange = () => draw();
  let drawn = 0; // a draw's number: one that a newer draw overtook while it fetched shows nothing
  async function draw() {
    const mine = ++drawn;
    const metric = root.querySelector("#sw-metric").value;
    const [s, runs, curves] = await Promise.all([
      api.get(`/api/sweeps/${id}`), api.get(`/api/runs${query({ sweep: id, limit: 500, sort: "id" })}`),
      api.get(`/api/sweeps/${id}/curves${query({ name: metric, x: root.querySelector("#sw-x").value, points: 100 })}`),
    ]);
    if (!root.querySelector("#sweep-runs") || mine !== drawn) return;
    const title = SWEEP_SERIES.find(([name]) => name === metric)[1];
    root.querySelector("#sweep-chart-title").textContent = `${title}, mean ± std over seeds`;
    root.querySelector("#sweep-counts").textContent = Object.entries(s.status_counts).map(([k, v]) => `${v} ${k}`).join(", ");
    root.querySelector("#sweep-runs tbody").innerHTML = runs.items.map((r) => html`<tr><td><a href="#/runs/${r.id}">${r.id}</a></td><td>${r.name}</td><td>${statusBadge(r.status)}</td><td>${progressBar(r.progress)}</td><td>${fmt(r.latest_success_rate)}</td></tr>`).join("");
    const groups = curves.groups.filter((g) => g.x.length);
    const el = root.querySelector("#sweep-chart");
    // a run imported from before the physical success was recorded has only the inserted share
    if (!groups.length) { el.innerHTML = html`<p class="muted">no evaluations of this series yet</p>`; return; }
    const grid = groups.reduce((a, b) => (b.x[b.x.length - 1] > a.x[a.x.length - 1] ? b : a)).x;
    const bands = groups.map((g) => ({ label: Object.values(g.group).join(" · ") || "all", x: grid, ...resample({ x: g.x, mean: g.mean, std: g.std }, grid) }));
    lineChart(el, "sweep", { xLabel: root.querySelector("#sw-x").value, yLabel: title, yRange: [0, 1], bands });
  }
  await draw();
  every(root, REFRESH_MS * 2, () => draw().catch(() => {}));
  return () => stop(root);
}
