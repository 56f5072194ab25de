// Studies: the list, and a form to start one from a built-in definition (with overrides as JSON).
import { api } from "/js/api.js";
import { progressBar, when } from "/js/format.js";
import { html } from "/js/html.js";
import { loadMeta } from "/js/meta.js";
import { REFRESH_MS, every, showError, stop } from "/js/view.js";

const counts = (c) => Object.entries(c).map(([k, v]) => `${v} ${k}`).join(", ") || "–";

export async function render(root) {
  const m = await loadMeta();
  root.innerHTML = html`<h1>Studies</h1>
    <div class="card"><h3>Start a study</h3>
      <form id="study-form" class="grid">
        <label>definition <select name="study">${m.studies.map((d) => html`<option value="${d.name}">${d.name}</option>`)}</select></label>
        <label>name <input name="name" maxlength="200" placeholder="optional"></label>
        <label style="grid-column: span 2">overrides (JSON) <textarea name="overrides" rows="2" placeholder='{"grid": {"seed": [0]}}'></textarea></label>
        <label title="take a run already queued, running or trained with exactly a grid point's config (in no study) instead of training it again"><input type="checkbox" name="reuse_runs"> reuse runs already here</label>
        <div><button type="submit">Start</button></div>
      </form>
      <p class="muted" id="study-desc"></p>
      <div class="field-error" id="study-error"></div></div>
    <table id="studies"><thead><tr><th>id</th><th>name</th><th>definition</th><th>status</th><th>progress</th><th>runs</th><th>evaluations</th><th>created</th></tr></thead><tbody></tbody></table>`;
  const form = root.querySelector("#study-form");
  const describe = () => {
    const d = m.studies.find((s) => s.name === form.study.value);
    root.querySelector("#study-desc").textContent = d ? `${d.description} (${d.runs} runs, ${d.evaluation_jobs} evaluations, ${d.evaluation_episodes} evaluation episodes)` : "";
  };
  form.study.onchange = describe;
  describe();
  form.onsubmit = async (ev) => {
    ev.preventDefault();
    const err = root.querySelector("#study-error");
    err.textContent = "";
    let overrides = {};
    try { overrides = form.overrides.value.trim() ? JSON.parse(form.overrides.value) : {}; } catch (e) { err.textContent = `overrides: not JSON (${e.message})`; return; }
    const body = { study: form.study.value, overrides, reuse_runs: form.reuse_runs.checked };
    if (form.name.value.trim()) body.name = form.name.value.trim();
    try {
      const s = await api.post("/api/studies", body);
      location.hash = `#/studies/${s.id}`;
    } catch (e) {
      err.textContent = Array.isArray(e.detail) ? e.detail.map((d) => `${d.loc.join(".")}: ${d.msg}`).join("; ") : String(e.detail ?? e);
    }
  };
  async function draw() {
    const list = await api.get("/api/studies");
    const body = root.querySelector("#studies tbody");
    if (!body) return;
    body.innerHTML = list.length ? list.map((s) => html`<tr><td><a href="#/studies/${s.id}">${s.id}</a></td><td>${s.name ?? ""}</td><td>${s.definition}</td><td>${s.status}</td><td>${progressBar(s.progress)}</td><td>${counts(s.runs)}</td><td>${counts(s.evaluations)} of ${s.evaluations_planned}</td><td>${when(s.created_at)}</td></tr>`).join("")
      : html`<tr><td colspan="8" class="muted">no studies yet</td></tr>`;
  }
  await draw().catch((e) => showError(root, e));
  every(root, REFRESH_MS * 2, () => draw().catch(() => {}));
  return () => stop(root);
}
