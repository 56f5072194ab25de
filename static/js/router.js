// Hash routes, one view at a time: each view module's render(root, params) draws into a fresh element and
// returns its cleanup. A view still loading when the user moves on writes into its detached element, never
// over the next view.
import { destroyCharts } from "/js/charts.js";
import { showError, stop } from "/js/view.js";
import * as compare from "/js/views/compare.js";
import * as episode from "/js/views/episode.js";
import * as run from "/js/views/run.js";
import * as runs from "/js/views/runs.js";
import * as studies from "/js/views/studies.js";
import * as study from "/js/views/study.js";
import * as submit from "/js/views/submit.js";
import * as sweep from "/js/views/sweep.js";
import * as sweeps from "/js/views/sweeps.js";

const main = document.getElementById("app");
const routes = [
  [/^#\/runs\/(\d+)$/, run],
  [/^#\/episodes\/(\d+)$/, episode],
  [/^#\/sweeps\/(\d+)$/, sweep],
  [/^#\/sweeps$/, sweeps],
  [/^#\/studies\/(\d+)$/, study],
  [/^#\/studies$/, studies],
  [/^#\/compare$/, compare],
  [/^#\/submit$/, submit],
  [/^#\/runs$/, runs],
];
let cleanup = null;

async function route() {
  if (cleanup) cleanup();
  cleanup = null;
  destroyCharts();
  const [path, q = ""] = location.hash.split("?");
  const hash = path || "#/runs";
  document.querySelectorAll("nav a").forEach((a) => a.classList.toggle("active", hash.startsWith(`#/${a.dataset.nav}`)));
  for (const [re, view] of routes) {
    const m = hash.match(re);
    if (!m) continue;
    const root = document.createElement("div");
    main.replaceChildren(root);
    try {
      const done = await view.render(root, { id: m[1] === undefined ? undefined : +m[1], query: new URLSearchParams(q) });
      if (root.isConnected) cleanup = done || (() => stop(root));
      else if (done) done();
    } catch (err) {
      showError(root, err);
    }
    main.dataset.view = hash.split("/")[1];
    return;
  }
  location.hash = "#/runs";
}

export function start() {
  window.addEventListener("hashchange", route);
  route();
}
