// Formatting for the views: numbers, times, durations, progress bars and status badges (and esc, for the
// views that still build HTML as plain strings).
import { esc, html } from "/js/html.js";

export { esc };
export const fmt = (v, d = 2) => (v === null || v === undefined ? "–" : Number(v).toFixed(d));
export const when = (t) => (t ? new Date(t).toLocaleString() : "–");
export const duration = (s) => (s === null || s === undefined ? "–" : s < 120 ? `${s.toFixed(0)} s` : s < 7200 ? `${(s / 60).toFixed(1)} min` : `${(s / 3600).toFixed(1)} h`);
export const progressBar = (p) => html`<span class="progress" title="${(100 * p).toFixed(0)}%"><span style="width:${(100 * p).toFixed(1)}%"></span></span>`;
export const statusBadge = (s) => html`<span class="status ${s}">${s}</span>`;
export const num = (v) => (v === "" ? undefined : Number(v));
