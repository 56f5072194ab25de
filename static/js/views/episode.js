// One recorded episode: the policy's joint targets (or actions) and the goal distance over time.
import { api } from "/js/api.js";
import { lineChart } from "/js/charts.js";
import { fmt } from "/js/format.js";
import { html } from "/js/html.js";
import { stop } from "/js/view.js";

export async function render(root, { id }) {
  const ep = await api.get(`/api/episodes/${id}`);
  const t = ep.trajectory;
  const dt = ep.meta.policy_dt_s || 1 / 60;
  const steps = t.action.length;
  const space = ep.meta.config.action_space;
  const shade = [];
  let start = null;
  t.disturbance_active.forEach((on, k) => {
    if (on && start === null) start = k;
    if (!on && start !== null) { shade.push([start * dt, k * dt]); start = null; }
  });
  if (start !== null) shade.push([start * dt, steps * dt]);
  // Joint position control: the policy's target q_desired as recorded (version 2); recordings made before it
  // (version 1, delta targets only) give it as q + 0.05 rad * action.
  const jp = space === "joint_position";
  const jointTitle = !jp ? "actions" : t.q_target ? "desired joint positions q_desired (the policy's targets)" : "desired joint positions: q + 0.05 rad · action";
  const penetration = ep.meta.max_penetration_mm;
  // the push on the peg (disturbance evaluations): its force and the policy steps it lasted (1-based, as the report)
  const force = ep.meta.disturbance_force_n;
  const pushed = t.disturbance_active.map((on, k) => (on ? k + 1 : null)).filter((k) => k !== null);
  const push = force && pushed.length
    ? `${fmt(Math.hypot(...force), 1)} N on the peg (${force.map((f) => fmt(f, 1)).join(", ")} N in world x, y, z) during steps ${pushed[0]}-${pushed[pushed.length - 1]}`
    : null;
  root.innerHTML = html`
    <h1>Episode ${id}</h1>
    <div class="card"><dl class="kv">
      <dt>run</dt><dd><a href="#/runs/${ep.run_id}">run ${ep.run_id}</a>, evaluation #${ep.evaluation_id} (${ep.meta.evaluation_kind || ""}, setting ${ep.setting})</dd>
      <dt>outcome</dt><dd>${ep.success ? "inserted" : "not inserted"} after ${ep.n_steps} steps (${(ep.n_steps * dt).toFixed(2)} s)</dd>
      <dt>physical</dt><dd id="ep-physical">${ep.meta.physical_success === undefined || ep.meta.physical_success === null ? "not recorded" : ep.meta.physical_success ? "yes" : "no"}${penetration === undefined || penetration === null ? "" : `; deepest contact penetration ${fmt(penetration, 3)} mm`}</dd>
      ${push ? html`<dt>disturbance</dt><dd id="ep-push">${push}</dd>` : ""}
      <dt>action space</dt><dd>${space}${jp && ep.meta.config.joint_target ? ` (${ep.meta.config.joint_target} targets)` : ""}</dd>
      <dt>replay</dt><dd><a class="replay" href="${ep.replay_url}" target="_blank" rel="noopener">replay in 3D</a></dd>
    </dl></div>
    <div class="charts">
      <div class="chart card"><h3>${jointTitle} (peg arm)</h3><div id="ep-actions-0"></div></div>
      <div class="chart card"><h3>${jointTitle} (hole arm)</h3><div id="ep-actions-1"></div></div>
      <div class="chart card"><h3 title="the sum of |achieved - desired| over the peg tip's and its axis point's coordinates in the hole frame; inserted below 10 mm">goal distance (mm, summed over 6 coordinates)${shade.length ? ", disturbance shaded" : ""}</h3><div id="ep-distance"></div></div>
    </div>`;
  const per = t.action[0] ? t.action[0].length / 2 : 0;
  for (const arm of [0, 1]) {
    const series = [];
    for (let j = 0; j < per; j++) {
      const value = !jp ? (a, k) => a[arm * per + j] : t.q_target ? (a, k) => t.q_target[k][arm][j] : (a, k) => t.q[k][arm][j] + 0.05 * a[arm * per + j];
      const points = t.action.map((a, k) => [k * dt, value(a, k)]);
      series.push({ label: `${jp ? "q_des" : "a"}${j + 1}`, points });
    }
    lineChart(root.querySelector(`#ep-actions-${arm}`), `episode-actions-${arm}`, { xLabel: "time (s)", yLabel: jp ? "rad" : "action", series, shade });
  }
  lineChart(root.querySelector("#ep-distance"), "episode-distance", { xLabel: "time (s)", yLabel: "mm", shade,
    series: [{ label: "goal distance", points: t.goal_distance_mm.map((d, k) => [k * dt, d]) }] });
  return () => stop(root);
}
