// HTML from template literals that escapes by default: html`<td>${name}</td>` escapes name; an html`` value,
// an array of them, or raw(trusted) goes in as it is; null, undefined and false are empty.
class Safe {
  constructor(s) { this.s = s; }
  toString() { return this.s; }
}

export const esc = (s) => String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
export const raw = (s) => new Safe(String(s));

const piece = (v) => (v instanceof Safe ? v.s : Array.isArray(v) ? v.map(piece).join("") : v === null || v === undefined || v === false ? "" : esc(v));

export function html(strings, ...values) {
  let out = strings[0];
  values.forEach((v, i) => { out += piece(v) + strings[i + 1]; });
  return new Safe(out);
}
