// The closed sets of names the API takes (GET /api/meta: action spaces, presets, statuses, evaluation kinds, ...),
// fetched once per page load: the UI's selects never list a value the server does not take.
import { api } from "/js/api.js";
import { html } from "/js/html.js";

let meta = null;
export function loadMeta() {
  meta = meta || api.get("/api/meta").catch((err) => { meta = null; throw err; });
  return meta;
}
export const options = (values, selected) => html`${values.map((v) => html`<option ${v === selected ? "selected" : ""}>${v}</option>`)}`;
const AXIS_LABELS = { env_steps: "env steps", epoch: "epochs" };
export const axisOptions = (m) => html`${m.x_axes.map((x) => html`<option value="${x}">${AXIS_LABELS[x] ?? x}</option>`)}`;

