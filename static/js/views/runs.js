// The runs table: filters, sort, pages, selection for the comparison; refreshed while shown.
import { api, query } from "/js/api.js";
import { duration, fmt, progressBar, statusBadge, when } from "/js/format.js";
import { html } from "/js/html.js";
import { loadMeta, options } from "/js/meta.js";
import { REFRESH_MS, every, stop } from "/js/view.js";

const runsState = { status: "", action_space: "", clearance_mm: "", preset: "", sort: "-id", limit: 50, offset: 0, selected: new Set() };

export async function render(root) {
  const s = runsState;
  const m = await loadMeta();
  const opt = (values, cur) => html`<option value="">all</option>${options(values, cur)}`;
  root.innerHTML = html`
    <h1>Runs</h1>
    <p id="workers-line" class="muted"></p>
    <div class="filters">
      <label>status <select name="status">${opt(m.statuses, s.status)}</select></label>
      <label>action space <select name="action_space">${opt(m.action_spaces, s.action_space)}</select></label>
      <label>clearance (mm) <input name="clearance_mm" type="number" step="0.1" min="0.1" max="10" value="${s.clearance_mm}"></label>
      <label>preset <select name="preset">${opt(m.presets, s.preset)}</select></label>
      <button id="compare-selected" class="secondary" disabled>Compare selected</button>
    </div>
    <div class="pager"><button class="secondary" id="prev">‹ prev</button><span id="page-info" class="muted"></span><button class="secondary" id="next">next ›</button></div>
    <table id="runs-table"><thead><tr>
      <th></th><th data-sort="id">id</th><th>name</th><th data-sort="action_space">action space</th><th data-sort="clearance_mm">clearance</th>
      <th data-sort="seed">seed</th><th data-sort="preset">preset</th><th data-sort="status">status</th><th data-sort="timesteps_done">progress</th>
      <th data-sort="latest_success_rate" title="the latest evaluation's physical success">success</th><th data-sort="started_at">started</th><th>duration</th>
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

  async function loadWorkers() {
    const line = root.querySelector("#workers-line");
    const alive = (await api.get("/api/workers")).filter((w) => w.alive);
    if (!line) return;
    line.innerHTML = alive.length ? html`Workers: ${alive.length} alive: ${alive.map((w, i) => html`${i ? "; " : ""}<span class="worker" data-worker-id="${w.id}">${w.hostname} (${w.device}, ${w.current_job_id ? `running job ${w.current_job_id}` : w.status}${w.slurm_job_id ? `, Slurm job ${w.slurm_job_id} on ${w.slurm_node || "?"}` : ""})</span>`)}`
      : "Workers: none alive (queued jobs wait for `dualarm worker`, `dualarm serve --workers N` or `dualarm workers slurm`).";
  }

  async function load() {
    loadWorkers().catch(() => {});
    const page = await api.get(`/api/runs${query({ status: s.status, action_space: s.action_space, clearance_mm: s.clearance_mm, preset: s.preset, sort: s.sort, limit: s.limit, offset: s.offset })}`);
    const tbody = root.querySelector("#runs-table tbody");
    if (!tbody) return;
    tbody.innerHTML = html`${page.items.map((r) => html`
      <tr data-run-id="${r.id}">
        <td><input type="checkbox" data-select="${r.id}" ${s.selected.has(r.id) ? "checked" : ""}></td>
        <td><a href="#/runs/${r.id}">${r.id}</a></td><td><a href="#/runs/${r.id}">${r.name}</a></td>
        <td>${r.action_space}</td><td>${fmt(r.clearance_mm, 1)} mm</td><td>${r.seed}</td><td>${r.preset}</td>
        <td>${statusBadge(r.status)}</td><td>${progressBar(r.progress)} ${(100 * r.progress).toFixed(0)}%</td>
        <td>${fmt(r.latest_success_rate)}</td><td>${when(r.started_at)}</td><td>${duration(r.duration_s)}</td>
      </tr>`)}`;
    if (!page.items.length) tbody.innerHTML = `<tr><td colspan="12" class="muted">No runs match. <a href="#/submit">Submit one</a>.</td></tr>`;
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
  return () => stop(root);
}
