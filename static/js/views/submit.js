// The forms: a training run, an evaluation, a sweep; a 422's errors shown beside their fields.
import { api } from "/js/api.js";
import { num } from "/js/format.js";
import { fieldErrorSpans, showFieldErrors } from "/js/forms.js";
import { html } from "/js/html.js";
import { loadMeta, options } from "/js/meta.js";
import { stop } from "/js/view.js";

export async function render(root, { query: p }) {
  const run = p.get("run") || "";
  const m = await loadMeta();
  root.innerHTML = html`
    <h1>Submit</h1>
    <h2>Training run</h2>
    <form id="run-form" class="card grid" novalidate>
      <label>action space <select name="action_space">${options(m.action_spaces)}</select></label>
      <label>clearance (mm) <input name="clearance_mm" type="number" step="any" value="2"></label>
      <label>seed <input name="seed" type="number" value="0"></label>
      <label>preset <select name="preset">${options(m.presets)}</select></label>
      <label>total env steps (blank: preset's) <input name="total_timesteps" type="number"></label>
      <label>initial offset <input name="initial_offset" type="number" step="any"></label>
      <label>cartesian orientation <select name="cartesian_orientation">${options(m.cartesian_orientations)}</select></label>
      <label>joint target (joint position) <select name="joint_target">${options(m.joint_targets)}</select></label>
      <label>demonstrations (oracle episodes) <input name="demonstrations" type="number" min="0"></label>
      <label>curriculum <select name="curriculum">${options(m.curricula)}</select></label>
      <label>demo batch share (0-0.9) <input name="demo_batch_share" type="number" step="any" min="0" max="0.9"></label>
      <label>BC weight (Q-filtered) <input name="bc_weight" type="number" step="any" min="0"></label>
      <label>Q-filter on BC <input name="q_filter" type="checkbox"></label>
      <label>BC on sampled actions <input name="bc_on_samples" type="checkbox"></label>
      <label>BC pretraining steps <input name="bc_pretrain_steps" type="number" min="0"></label>
      <label>DAgger rounds (oracle labels the clone's states) <input name="dagger_rounds" type="number" min="0"></label>
      <label>DAgger episodes per round <input name="dagger_episodes" type="number" min="1"></label>
      <label>demo starts (fraction) <input name="demo_starts" type="number" step="any" min="0" max="1"></label>
      <label>critic LayerNorm <input name="critic_layer_norm" type="checkbox"></label>
      <label>normalize observations <input name="normalize_observations" type="checkbox"></label>
      <label>joint residual (joint position) <input name="joint_residual" type="checkbox"></label>
      <label>physical reward (contact under half the clearance) <input name="physical_reward" type="checkbox"></label>
      <label>... training episodes end at a press (needs the physical reward) <input name="terminate_on_press" type="checkbox"></label>
      <label>... reward of a pressed step, negated (0-10, needs the physical reward) <input name="press_penalty" type="number" step="any" min="0" max="10"></label>
      <label>clearance curriculum: start at (mm, blank: none) <input name="clearance_mm_start" type="number" step="any"></label>
      <label>... switch at evaluation inserted share <input name="clearance_switch_at" type="number" step="any" min="0" max="1"></label>
      <label>fine-tune: start from run (id, blank: from scratch) <input name="init_from_run" type="number" min="1"></label>
      <label>... its model <select name="init_from_model">${options(m.init_models)}</select></label>
      <label>... with its optimisers' state <input name="init_optimizers" type="checkbox"></label>
      <label>... critic-only gradient steps first (actor frozen) <input name="actor_freeze_steps" type="number" min="0"></label>
      <label>... anchor to its actions (weight, blank: none) <input name="anchor_weight" type="number" step="any" min="0"></label>
      <label>training disturbance (N) <input name="disturbance_n" type="number" step="any"></label>
      <label>training peg offset (mm) <input name="peg_offset_mm" type="number" step="any"></label>
      <label>preset overrides (JSON) <textarea name="overrides" rows="2" placeholder='{"net_arch_pi": [128, 128]}'></textarea></label>
      <label>priority <input name="priority" type="number" value="0"></label>
      <div><button type="submit">Queue run</button><div class="form-error error"></div></div>
    </form>
    <h2>Evaluation</h2>
    <form id="eval-form" class="card grid" novalidate>
      <label>run id <input name="run_id" type="number" value="${run}"></label>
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
  // The options: their defaults, then the preset's run options for the action space (the recipe preset's), shown
  // in the form as what the request will send; changing the preset or the action space fills them in again.
  const presetOptions = () => {
    const { preset, ...defaults } = m.run_defaults;  // the select's own choice stays
    setDefaults(runForm, defaults);
    const given = (m.preset_run_options[runForm.elements.preset.value] || {})[runForm.elements.action_space.value] || {};
    setDefaults(runForm, given);
    runForm.elements.overrides.value = given.overrides ? JSON.stringify(given.overrides) : "";
    runForm.elements.total_timesteps.value = given.total_timesteps ?? "";
    const note = runForm.querySelector("#preset-options");
    note.textContent = Object.keys(given).length
      ? `filled in from the ${runForm.elements.preset.value} preset: ${Object.keys(given).join(", ")}` : "";
  };
  runForm.insertAdjacentHTML("afterbegin", html`<p class="muted" id="preset-options"></p>`);
  runForm.elements.preset.value = m.run_defaults.preset;
  presetOptions();
  runForm.elements.preset.onchange = presetOptions;
  runForm.elements.action_space.onchange = presetOptions;
  const clone = p.get("clone");
  if (clone) await fillFrom(runForm, clone);
  runForm.onsubmit = async (ev) => {
    ev.preventDefault();
    const f = Object.fromEntries(new FormData(runForm));
    let overrides;
    try { overrides = f.overrides.trim() ? JSON.parse(f.overrides) : undefined; } catch (err) { showFieldErrors(runForm, `overrides: invalid JSON: ${err.message}`); return; }
    const body = runBody(runForm);
    body.overrides = overrides;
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
  return () => stop(root);
}

// The training config's defaults come from the server (GET /api/meta: run_defaults, from TrainConfig): none typed in here.
function setDefaults(form, defaults) {
  for (const [name, value] of Object.entries(defaults)) {
    const el = form.elements[name];
    if (!el || (value !== null && typeof value === "object")) continue;  // no overrides
    if (value === null) el.value = "";  // a blank budget, no clearance curriculum
    else if (el.type === "checkbox") el.checked = value === true;
    else el.value = String(value);
  }
}

// The request body: one key per named field, typed by its input (checkbox, number, select/text).
function runBody(form) {
  const body = {};
  for (const el of form.querySelectorAll("[name]")) {
    if (el.name === "overrides") continue;
    if (el.type === "checkbox") body[el.name] = el.checked;
    else if (el.type === "number") body[el.name] = num(el.value);
    else body[el.name] = el.value;
  }
  return body;
}

// "clone and edit": the form filled with a run's options (its overrides as JSON), to change and queue as a new run
async function fillFrom(form, runId) {
  const { config } = await api.get(`/api/runs/${runId}/config`);
  for (const el of form.querySelectorAll("[name]")) {
    if (el.name === "overrides") {
      const set = Object.fromEntries(Object.entries(config.overrides || {}).filter(([, v]) => v !== null));
      el.value = Object.keys(set).length ? JSON.stringify(set) : "";
    } else if (el.type === "checkbox") {
      el.checked = Boolean(config[el.name]);
    } else if (el.name in config) {
      el.value = config[el.name] ?? "";
    }
  }
  form.insertAdjacentHTML("afterbegin", html`<p class="muted" id="cloned-from">filled from run ${runId}: change what you like and queue it as a new run</p>`);
}

