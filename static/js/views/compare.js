// Runs side by side: overlaid, or grouped by action space and clearance (mean ± std over seeds).
import { api, query } from "/js/api.js";
import { lineChart, linspace, meanStd } from "/js/charts.js";
import { html } from "/js/html.js";
import { axisOptions, loadMeta } from "/js/meta.js";
import { REFRESH_MS, every, stop } from "/js/view.js";

export async function render(root, { query: p }) {
  const m = await loadMeta();
  const ids = (p.get("ids") || "").split(",").filter(Boolean).map(Number);
  const mode = p.get("mode") || "overlay";
  const x = p.get("x") || "env_steps";
  const name = p.get("name") || "eval/physical_success_rate";
  root.innerHTML = html`
    <h1>Compare</h1>
    <div class="filters">
      <label>runs (ids) <input id="cmp-ids" value="${ids.join(",")}" placeholder="1,2,3"></label>
      <label>view <select id="cmp-mode"><option value="overlay">overlay</option><option value="grouped">grouped: action space × clearance, mean ± std over seeds</option></select></label>
      <label>x-axis <select id="cmp-x">${axisOptions(m)}</select></label>
      <label>series <input id="cmp-name" value="${name}"></label>
      <button id="cmp-go">Show</button>
    </div>
    <div class="card"><div id="compare-chart"></div></div><div id="compare-legend" class="muted"></div>`;
  root.querySelector("#cmp-mode").value = mode;
  root.querySelector("#cmp-x").value = x;
  root.querySelector("#cmp-go").onclick = () => {
    location.hash = `#/compare${query({ ids: root.querySelector("#cmp-ids").value.replace(/\s/g, ""), mode: root.querySelector("#cmp-mode").value, x: root.querySelector("#cmp-x").value, name: root.querySelector("#cmp-name").value })}`;
  };
  if (!ids.length) { root.querySelector("#compare-chart").innerHTML = html`<p class="muted">Select runs in the Runs table, or type their ids.</p>`; return () => stop(root); }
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
  return () => stop(root);
}
