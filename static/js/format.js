// Formatting for the views: escaping, numbers, times, durations, progress bars and status badges.
export const esc = (s) => String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
export const fmt = (v, d = 2) => (v === null || v === undefined ? "–" : Number(v).toFixed(d));
export const when = (t) => (t ? new Date(t).toLocaleString() : "–");
export const duration = (s) => (s === null || s === undefined ? "–" : s < 120 ? `${s.toFixed(0)} s` : s < 7200 ? `${(s / 60).toFixed(1)} min` : `${(s / 3600).toFixed(1)} h`);
export const progressBar = (p) => `<span class="progress" title="${(100 * p).toFixed(0)}%"><span style="width:${(100 * p).toFixed(1)}%"></span></span>`;
export const statusBadge = (s) => `<span class="status ${esc(s)}">${esc(s)}</span>`;
export const num = (v) => (v === "" ? undefined : Number(v));
