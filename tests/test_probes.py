"""The probes under scripts/ whose figures docs/RESULTS.md quotes: the parts of them that a wrong index or a
wrong action space would make silently wrong, on the real env and a real (smoke) run."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import envs
from envs.dual_arm_env import ARM_OBS_DIM, ARM_OBS_LAYOUT
from jobs.config import TrainConfig
from worker.training.demonstrations import add_oracle_demonstrations
from worker.training.train import build_model, make_demo_buffer, train

ROOT = Path(__file__).resolve().parents[1]


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bc_ceiling_hides_exactly_both_arms_velocities_and_torques():
    bc_ceiling = _script("bc_ceiling")
    env = gym.make(envs.ENV_ID, action_space="joint_position", max_episode_steps=30)
    hidden = bc_ceiling.HideFeatures(gym.make(envs.ENV_ID, action_space="joint_position", max_episode_steps=30),
                                     ["velocity", "torque"])
    env.reset(seed=4)
    hidden.reset(seed=4)
    for _ in range(5):
        action = env.action_space.sample()
        plain, *_ = env.step(action)
        masked, *_ = hidden.step(action)
    zeroed = np.flatnonzero(masked["observation"] == 0.0)
    expected = [arm * ARM_OBS_DIM + i for arm in range(2) for part in ("q_dot", "torque")
                for i in range(ARM_OBS_LAYOUT[part].start, ARM_OBS_LAYOUT[part].stop)]
    assert sorted(zeroed) == expected
    assert np.all(plain["observation"][expected] != 0.0)  # they were there to hide
    kept = np.setdiff1d(np.arange(2 * ARM_OBS_DIM), expected)
    np.testing.assert_array_equal(masked["observation"][kept], plain["observation"][kept])
    np.testing.assert_array_equal(masked["achieved_goal"], plain["achieved_goal"])
    env.close()
    hidden.close()


def test_evaluate_model_reports_wilson_counts_and_refuses_a_stiffness_probe_without_stiffness(tmp_path):
    run = tmp_path / "run"
    train(TrainConfig(action_space="cartesian_impedance", clearance_mm=2.0, seed=0, preset="smoke", epochs=2), run)
    command = [sys.executable, str(ROOT / "scripts" / "evaluate_model.py"), str(run), "--checkpoint", "final",
               "--episodes", "2"]
    out = subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "2 episodes: inserted at the end 0/2 (Wilson 95% 0.00-0.66), physically (the service's success) 0/2 (0.00-0.66)" in out.stdout
    refused = subprocess.run([*command, "--stiffness", "nominal"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert refused.returncode == 2
    assert "--stiffness nominal: only a variable_impedance run has stiffness actions (this run: cartesian_impedance)" in refused.stderr


def test_bc_ceiling_cartesian_joint_action_is_a_task_its_labelling_oracle_solves():
    """The probe's wrapper (a Cartesian lead made a joint target through J(q)^+) with the oracle that labels its
    actions: the demonstration it records inserts, and its stored actions are the wrapper's 12 Cartesian leads."""
    bc_ceiling = _script("bc_ceiling")
    config = TrainConfig(action_space="joint_position", clearance_mm=2.0, seed=0, preset="demos", demonstrations=1,
                         demo_batch_share=0.5)
    preset = config.resolved_preset()
    env = bc_ceiling.CartesianJointAction(gym.make(envs.ENV_ID, max_episode_steps=preset.env.max_episode_steps,
                                                   **config.env_options()))
    assert env.action_space.shape == (12,)
    model = build_model(config, preset, env, "cpu")
    buffer = make_demo_buffer(model, config, preset)
    stats = add_oracle_demonstrations(model, env, 1, seed=0, buffer=buffer, oracle_class=bc_ceiling.CartesianLabelOracle)
    assert stats.successes == 1
    actions = buffer.actions[: stats.env_steps, 0]
    assert actions.shape == (stats.env_steps, 12) and np.abs(actions).max() <= 1.0
    assert np.abs(actions[:, :3]).max() == 1.0  # the approach saturates the peg arm's 1 cm lead
    env.close()


def test_failure_modes_tells_the_end_states_apart_and_runs_on_a_real_run(tmp_path):
    failure_modes = _script("failure_modes")
    from envs.assets import PegHoleGeometry

    g = PegHoleGeometry(clearance_mm=2.0)  # bore radius 13 mm, wall 8 mm, 40 mm deep

    def goal(lateral_mm, height_mm, tilt_deg=0.0):
        tip = np.array([lateral_mm / 1000, 0.0, height_mm / 1000])
        t = np.radians(tilt_deg)
        return np.concatenate([tip, tip + 0.06 * np.array([np.sin(t), 0.0, np.cos(t)])])

    assert failure_modes.classify(goal(0.5, 1.0), True, g)[0] == "inserted"
    assert failure_modes.classify(goal(3.0, 41.0), False, g)[0] == "mouth"      # on the rim, just off the bore
    assert failure_modes.classify(goal(20.0, 55.0), False, g)[0] == "mouth"     # in front of the opening, within a wall
    assert failure_modes.classify(goal(35.0, 17.0), False, g)[0] == "beside"    # past the opening, outside the bore
    assert failure_modes.classify(goal(0.3, 10.6), False, g)[0] == "short"     # in the bore, short of the bottom
    assert failure_modes.classify(goal(14.0, 10.6), False, g)[0] == "beside"   # as deep, but outside the bore
    assert failure_modes.classify(goal(5.0, 200.0), False, g)[0] == "away"
    assert failure_modes.classify(goal(60.0, 20.0), False, g)[0] == "beside"
    assert failure_modes.classify(goal(200.0, 20.0), False, g)[0] == "away"     # below the opening, but far off
    kind, lateral, height, tilt = failure_modes.classify(goal(3.0, 41.0, tilt_deg=12.0), False, g)
    assert (round(1000 * lateral, 3), round(1000 * height, 3), round(tilt, 3)) == (3.0, 41.0, 12.0)

    run = tmp_path / "run"
    train(TrainConfig(action_space="variable_impedance", clearance_mm=2.0, seed=0, preset="smoke", epochs=2), run)
    command = [sys.executable, str(ROOT / "scripts" / "failure_modes.py"), str(run), "--checkpoint", "final",
               "--episodes", "2", "--handover", "5"]
    out = subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "2 episodes: inserted 0, " in out.stdout and "(inserted: Wilson 95% 0.00-0.66)" in out.stdout
    assert "the oracle inserted after 0 of the 2 failed episodes (5 steps each)" in out.stdout


def test_warm_start_probe_starts_from_the_given_model_in_the_new_setting(tmp_path):
    """The probe's run starts from the saved model's networks and entropy coefficient (a fresh SAC's is 1.0) and
    trains in the setting it is given (0.5 mm, physical reward)."""
    import json

    import torch
    from stable_baselines3 import SAC

    run = tmp_path / "source"
    train(TrainConfig(action_space="cartesian_impedance", clearance_mm=2.0, seed=0, preset="smoke", epochs=4), run)
    source = float(torch.exp(SAC.load(run / "model.zip", device="cpu").log_ent_coef.detach()))
    assert abs(source - 1.0) > 0.01
    out_dir = tmp_path / "probe"
    command = [sys.executable, str(ROOT / "scripts" / "warm_start_probe.py"), str(run / "model.zip"), str(out_dir),
               "--clearance", "0.5", "--physical-reward", "--total-timesteps", "60", "--preset", "smoke",
               "--action-space", "cartesian_impedance"]
    out = subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert f"ent_coef {source:.4g}" in out.stdout
    assert json.loads(out.stdout.strip().splitlines()[-1])["env_steps"] == 60
    config = json.loads((out_dir / "config.json").read_text())["config"]
    assert (config["clearance_mm"], config["physical_reward"]) == (0.5, True)


def test_report_sweep_counts_seeds_not_runs_in_a_curves_label():
    """Two runs of one seed (e.g. of two budgets) on one curve are not "2 seeds" (the session-23 figure said so)."""
    report_sweep = _script("report_sweep")
    assert report_sweep.curve_label("cartesian_impedance", "plain", [0, 0]).endswith("(2 runs, 1 seed)")
    assert report_sweep.curve_label("cartesian_impedance", "plain", [0, 1]).endswith("(2 seeds)")
    assert report_sweep.curve_label("cartesian_impedance", "plain", [3]).endswith("(1 seed)")


def test_report_sweep_cell_table_counts_runs_and_seeds(capsys):
    """The per-cell table's count column says runs and seeds apart (it said "seeds" for a count of runs)."""
    report_sweep = _script("report_sweep")
    row = {"first_steps": 10000, "best": 0.9, "fresh": {}, "env_steps": 20000, "wall_min": 20.0}
    report_sweep.print_cells({("cartesian_impedance", 2.0, "recipe"): [{**row, "seed": 0}, {**row, "seed": 0}],
                              ("joint_position", 2.0, "recipe"): [{**row, "seed": 0}, {**row, "seed": 1}]}, 0.9)
    lines = {line.split(" | ")[0]: line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")}
    assert "| runs (env steps run) | runs >= 90% |" in lines["| action space"]
    assert " | 2 runs, 1 seed (20k, 20k) | 2 | " in lines["| cartesian_impedance"]
    assert " | 2 seeds (20k, 20k) | 2 | " in lines["| joint_position"]


def test_report_sweep_recipe_names_every_option_that_differs_from_its_default():
    """Runs that differ in any training option get different recipes, so never one cell or one curve (runs
    frozen with ``actor_freeze_steps`` were described as their unfrozen twins)."""
    from jobs.config import RUN_IDENTITY, TrainConfig

    report_sweep = _script("report_sweep")
    fields = TrainConfig.model_fields
    # The options that only count beside another are set, so that each one can change what is described.
    base = {"action_space": "joint_position", "clearance_mm": 2.0, "seed": 0, "preset": "recipe",
            **{k: f.default for k, f in fields.items() if k not in RUN_IDENTITY and k != "overrides"},
            "bc_weight": 5.0, "dagger_rounds": 2, "init_from_run": 3, "clearance_mm_start": 2.0}

    def another(value):
        if isinstance(value, bool):
            return not value
        if isinstance(value, (int, float)):
            return value + 7
        return 5 if value is None else f"other-{value}"

    assert report_sweep.recipe(base) != "plain"
    for key in fields:
        if key in (*RUN_IDENTITY, "total_timesteps", "epochs", "overrides"):
            continue
        changed = {**base, key: another(base[key])}
        assert report_sweep.recipe(changed) != report_sweep.recipe(base), key


def test_report_sweep_csv_holds_the_per_episode_series(tmp_path):
    """A run's CSV carries its evaluations and, per training episode, its success, the policy's entropy and a
    fine-tune's action gap to its source (the series that showed where a fine-tune breaks)."""
    import csv

    report_sweep = _script("report_sweep")
    series = {"eval/physical_success_rate": [(10, 0.5, 1.0)], "train/episode_success": [(4, 1.0, 0.5)],
              "train/policy_entropy": [(4, -13.5, 0.5)], "train/source_action_gap": [(4, 0.03, 0.5)],
              "train/critic_loss": [(10, 2.0, 1.0)]}
    report_sweep.write_csv(tmp_path / "run.csv", series)
    with open(tmp_path / "run.csv", newline="") as f:
        rows = {(r["name"], int(r["env_steps"])): float(r["value"]) for r in csv.DictReader(f)}
    assert rows == {("eval/physical_success_rate", 10): 0.5, ("train/episode_success", 4): 1.0,
                    ("train/policy_entropy", 4): -13.5, ("train/source_action_gap", 4): 0.03}


def test_plot_series_reads_report_sweeps_csvs_back_into_one_table_and_figure(tmp_path):
    """Curves of different sessions from their CSVs alone: each row says where its physical success first reached
    the target and whether it held (the inserted share only where a CSV has no physical series); a curve that
    names no file is refused with its label."""
    report_sweep = _script("report_sweep")
    physical = [(10000, 0.0, 60.0), (20000, 0.93, 120.0), (30000, 0.8, 180.0), (40000, 1.0, 240.0)]
    inserted = [(s, min(1.0, v + 0.1), t) for s, v, t in physical]
    report_sweep.write_csv(tmp_path / "a.csv", {"eval/physical_success_rate": physical, "eval/success_rate": inserted,
                                                "train/episode_success": [(100, 0.0, 1.0), (200, 1.0, 2.0)]})
    report_sweep.write_csv(tmp_path / "b.csv", {"eval/success_rate": [(10000, 0.5, 60.0), (20000, 0.95, 120.0)]})
    out = tmp_path / "fig" / "curves.png"
    command = [sys.executable, str(ROOT / "scripts" / "plot_series.py"), "--out", str(out),
               "--panel", "seed 0", f"the recipe=a=b={tmp_path / 'a.csv'}", "--panel", "seed 1", f"old run={tmp_path / 'b.csv'}"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    rows = [line for line in done.stdout.splitlines() if line.startswith("| seed")]
    # a label may hold "=": the path is what follows the last one
    assert rows == ["| seed 0 | the recipe=a=b | 4 (to 40000) | 20000 | 0.67 | 1.00 (40000) | 1.00 | 1/2 |",
                    "| seed 1 | old run | 2 (to 20000) | 20000 | 1.00 | 0.95 (20000) | 0.95 | 0/0 |"]
    assert out.stat().st_size > 10_000
    missing = subprocess.run([*command[:4], "--panel", "seed 0", f"gone={tmp_path / 'none.csv'}"], capture_output=True,
                             text=True, timeout=120, cwd=ROOT)
    assert missing.returncode == 2 and f"--panel 'seed 0': '{tmp_path / 'none.csv'}' (gone) is not a file" in missing.stderr


def test_press_timing_counts_the_presses_while_inserted_and_runs_on_a_real_run(tmp_path):
    """A press counts only while inserted and at or past the bound; the reward is the inserted steps below it; the
    press's times are from the first insertion. Then the script on a smoke run's model in the 0.5 mm hole."""
    press_timing = _script("press_timing")
    inserted = [False, False, True, True, True, True, False, True]
    depth = [0.9, 0.1, 0.1, 0.30, 0.25, 0.1, 0.5, 0.2]  # the 0.9 and 0.5 are not inserted: no press
    row = press_timing.summarize_episode(inserted, depth, bound_mm=0.25, physical=False)
    assert row == {"physical": False, "inserted_at_end": True, "first_inserted": 2, "inserted_steps": 5,
                   "pressed_steps": 2, "first_press_after": 1, "last_press_after": 2, "deepest_inserted_mm": 0.3,
                   "reward": 3}
    never = press_timing.summarize_episode([False, False], [0.4, 0.0], bound_mm=0.25, physical=False)
    assert (never["first_inserted"], never["pressed_steps"], never["reward"], never["first_press_after"]) == (None, 0, 0, None)

    run = tmp_path / "run"
    train(TrainConfig(action_space="joint_position", clearance_mm=2.0, seed=0, preset="smoke", epochs=2), run)
    command = [sys.executable, str(ROOT / "scripts" / "press_timing.py"), str(run), "--checkpoint", "final",
               "--episodes", "2", "--clearance-mm", "0.5"]
    out = subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "bound 0.25 mm" in out.stdout and "'clearance_mm': 0.5" in out.stdout
    assert "2 episodes: physical 0, inserted at the end but not physical 0" in out.stdout


def test_press_location_places_contacts_in_the_hole_frame_and_runs_on_a_real_run(tmp_path):
    """A contact is placed by its normal (along the axis: the bottom) and its height (near the opening: the rim);
    the hole frame's origin is the inner bottom's centre; a failed episode is told by its deepest press. Then the
    script on a smoke run's model in the 0.5 mm hole."""
    press_location = _script("press_location")
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # the hole turned 90 deg about z
    hole_pos = np.array([0.5, 0.0, 0.3])
    # 11 mm off the axis, 2 mm above the inner bottom (10 mm above the hole link's origin + 10 mm bottom)
    point = hole_pos + quarter @ np.array([0.0, 0.011, 0.012])
    height, radius, axial = press_location.contact_in_hole_frame(point, quarter @ np.array([0.0, 0.0, 1.0]), hole_pos,
                                                                 quarter, 0.010)
    assert (round(height, 6), round(radius, 6), round(axial, 6)) == (2.0, 11.0, 1.0)
    assert press_location.contact_in_hole_frame(point, quarter @ np.array([0.6, 0.8, 0.0]), hole_pos, quarter, 0.010)[2] < 1e-9
    assert press_location.place(0.0, 1.0, 40.0) == "bottom"
    assert press_location.place(39.0, 0.02, 40.0) == "rim"
    assert press_location.place(1.4, 0.0, 40.0) == "wall"
    assert press_location.place(34.0, 0.6, 40.0) == "bottom"  # an axial normal is the bottom's wherever it is read

    row = press_location.summarize_episode([(70, "bottom", 0.30), (200, "wall", 0.41), (201, "wall", 0.26)],
                                           physical=False, inserted_at_end=True, first_inserted=70)
    assert row["first_inserted"] == 70 and row["pressed_steps"] == 3 and row["per_place"] == {"bottom": 1, "wall": 2}
    assert row["first_press"] == {"step": 70, "place": "bottom", "depth_mm": 0.3}
    assert row["deepest_press"] == {"step": 200, "place": "wall", "depth_mm": 0.41}
    assert press_location.failure_kind(row) == "pressed: wall"
    missed = press_location.summarize_episode([], physical=False, inserted_at_end=False)
    assert press_location.failure_kind(missed) == "not inserted" and missed["first_press"] is None
    assert press_location.failure_kind(press_location.summarize_episode([], True, True)) is None

    run = tmp_path / "run"
    train(TrainConfig(action_space="joint_position", clearance_mm=2.0, seed=0, preset="smoke", epochs=2), run)
    command = [sys.executable, str(ROOT / "scripts" / "press_location.py"), str(run), "--checkpoint", "final",
               "--episodes", "2", "--clearance-mm", "0.5"]
    out = subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "bound 0.25 mm" in out.stdout and "'clearance_mm': 0.5" in out.stdout
    assert "2 episodes: physical 0; failed 2: not inserted 2" in out.stdout


def test_press_location_places_the_pushed_oracle_s_presses_on_the_bore_and_leaves_the_env_s_measure(make_env):
    """The oracle's joint-position insertion at 0.5 mm with its hardest sideways push (tests/envs/test_oracle.py:
    it sinks the peg into the wall past the bound): through ``DeepestContact`` every step's penetration is the
    unwrapped episode's, and each pressed step's deepest contact is on the bore (a radial normal, about the bore's
    12.25 mm from the axis, inside the hole's 40 mm), not the bottom."""
    from envs.oracle import InsertionOracle

    press_location = _script("press_location")

    def episode(watch: bool):
        env = make_env(action_space="joint_position", clearance_mm=0.5, terminate_on_success=False)
        contact = press_location.DeepestContact(env) if watch else None
        env.reset(seed=1)
        oracle = InsertionOracle(env, side_push_steps=30)
        oracle.reset()
        steps = []
        for _ in range(160):
            if contact:
                contact.reset()
            _, _, _, _, info = env.step(oracle.act())
            where = (contact.height_mm, contact.radius_mm, contact.axial) if contact else None
            steps.append((info["is_success"], info["penetration_mm"], where))
        return steps

    watched, plain = episode(True), episode(False)
    assert [p for _, p, _ in watched] == [p for _, p, _ in plain]
    pressed = [where for inserted, depth, where in watched if inserted and depth >= 0.25]
    assert len(pressed) >= 3, "the hardest push must press past the bound"
    for height, radius, axial in pressed:
        assert axial < 0.5 and 0.0 <= height <= 40.0 and abs(radius - 12.25) < 1.0
        assert press_location.place(height, axial, 40.0) in ("wall", "rim")


def test_a_probed_runs_episode_env_is_the_runs_task_to_its_limit_in_the_hole_asked_for():
    """``ProbedRun.episode_env``: the run's action space and start spread, its episode limit plus the extra steps,
    no end at the first insertion, and the run's own hole unless another is named."""
    from worker.training.probe import ProbedRun

    config = TrainConfig(action_space="variable_impedance", clearance_mm=3.0, seed=0, preset="smoke", initial_offset=0.05)
    preset = config.resolved_preset()
    run = ProbedRun(layout=None, config=config.model_dump(mode="json"), preset=preset.model_dump(mode="json"),
                    model_path=None, model=None)
    own, other = run.episode_env(), run.episode_env(clearance_mm=0.5, extra_steps=7)
    try:
        assert own.spec.max_episode_steps == preset.env.max_episode_steps
        assert other.spec.max_episode_steps == preset.env.max_episode_steps + 7
        for env, clearance in ((own, 3.0), (other, 0.5)):  # 3 mm: not the env's default (2 mm)
            task = env.unwrapped.task
            assert task.geometry.clearance_mm == clearance
            assert env.unwrapped.config.action_space == "variable_impedance"
            assert env.unwrapped.config.initial_offset == 0.05 and env.unwrapped.config.terminate_on_success is False
    finally:
        own.close()
        other.close()


def test_report_sweep_states_a_fresh_evaluation_with_the_services_wilson_interval():
    """The 50-episode cell is k/n with the interval the study report uses; an evaluation of no episodes says so."""
    report_sweep = _script("report_sweep")
    assert report_sweep.rate_with_interval({"episodes": 50, "physical_success_rate": 0.9}) == "45/50 (0.79-0.96)"
    assert report_sweep.rate_with_interval({"episodes": 50, "physical_success_rate": 0.0}) == "0/50 (0.00-0.07)"
    assert report_sweep.rate_with_interval({"episodes": 0, "physical_success_rate": None}) == "no episodes"
