// Sweeps: open one by id.
import { html } from "/js/html.js";
import { stop } from "/js/view.js";

export async function render(root) {
  root.innerHTML = html`<h1>Sweeps</h1><div class="filters"><label>sweep id <input id="sweep-id" type="number" min="1"></label><button id="sweep-go">Open</button></div>
    <p class="muted">Create one under <a href="#/submit">Submit</a>; a sweep's runs are also in the Runs table.</p>`;
  root.querySelector("#sweep-go").onclick = () => { location.hash = `#/sweeps/${root.querySelector("#sweep-id").value}`; };
  return () => stop(root);
}
