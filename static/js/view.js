// What every view shares: its refresh timers (tied to its root element: they end when it leaves the page) and
// how it shows an error.
import { ApiError } from "/js/api.js";
import { esc } from "/js/format.js";

export const REFRESH_MS = 3000;
const timers = new WeakMap();

// fn every ms while root is on the page
export function every(root, ms, fn) {
  if (!root.isConnected) return;
  const id = setInterval(() => { if (!root.isConnected) clearInterval(id); else fn(); }, ms);
  timers.set(root, [...(timers.get(root) || []), id]);
}

// a view's cleanup: its timers stop
export function stop(root) {
  (timers.get(root) || []).forEach(clearInterval);
  timers.delete(root);
}

export function showError(root, err) {
  const msg = err instanceof ApiError ? `HTTP ${err.status}: ${typeof err.detail === "string" ? err.detail : JSON.stringify(err.detail)}` : String(err);
  root.insertAdjacentHTML("afterbegin", `<p class="error" data-role="error">${esc(msg)}</p>`);
}
