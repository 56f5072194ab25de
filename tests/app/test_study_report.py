"""The report's maths against numbers worked out by hand: durations with a failure counted as the cap, the
offset bins, means and population standard deviations over episodes and over seeds, and verdicts that flip
when their data does."""

import numpy as np
import pytest

from app.services.study_report import (
    EvalInfo, RunInfo, bin_index, disturbance_panel, duration, learning_panel, panel_rows, peg_offset_panel,
    q_desired_panel, transfer_panel,
)

SPACES = ("joint_position", "cartesian_impedance", "variable_impedance")


def _runs(clearances=(2.0,), seeds=(0, 1), status="succeeded", cap=100):
    out, i = [], 1
    for s in SPACES:
        for c in clearances:
            for seed in seeds:
                out.append(RunInfo(id=i, action_space=s, clearance_mm=c, seed=seed, status=status, max_episode_steps=cap, code="git:abc"))
                i += 1
    return out


def _evals(runs, panel):
    return [EvalInfo(id=100 + r.id, run_id=r.id, panel=panel, status="succeeded") for r in runs]


def _ep(setting=0.0, success=False, first=None, offset=None, physical=None):
    return {"setting": setting, "episode": 0, "success": success, "physical_success": success if physical is None else physical,
            "first_success_step": first, "ee_offset_mm": offset, "disturbance_n": 1.0}


def test_duration_and_bins():
    assert duration({"first_success_step": 37}, 400) == 37
    assert duration({"first_success_step": None}, 400) == 400  # a failure counts as the step limit
    edges = [0.0, 10.0, 20.0, 40.0]
    assert [bin_index(v, edges) for v in (0.0, 9.99, 10.0, 39.0, 40.0, 500.0, -1.0)] == [0, 0, 1, 2, 2, 2, 0]


def test_disturbance_means_pool_episodes_and_the_verdict_flips():
    runs = _runs()  # 2 seeds per space at 2 mm, cap 100
    evals = _evals(runs, "disturbance")
    episodes = {}
    for r in runs:
        if r.action_space == "joint_position":  # seed 0: 10 steps at 5 mm, a failure (100) at 15 mm; seed 1: 30 at 5 mm
            episodes[100 + r.id] = ([_ep(success=True, first=10, offset=5.0), _ep(offset=15.0)] if r.seed == 0
                                    else [_ep(success=True, first=30, offset=5.0)])
        else:
            episodes[100 + r.id] = [_ep(success=True, first=60, offset=5.0)]
    p = disturbance_panel(runs, evals, episodes, edges=[0.0, 10.0, 20.0], recovered=0.5)
    jp = next(g for g in p["data"]["groups"] if g["action_space"] == "joint_position")
    assert jp["episodes"] == 3 and jp["mean_duration"] == pytest.approx((10 + 100 + 30) / 3)
    assert jp["std_duration"] == pytest.approx(np.std([10, 100, 30]))
    assert jp["bins"][0]["mean_duration"] == 20.0 and jp["bins"][0]["std_duration"] == 10.0 and jp["bins"][0]["episodes"] == 2
    assert jp["bins"][1]["mean_duration"] == 100.0  # the failure at 15 mm: the cap
    assert jp["inserted"] == pytest.approx(2 / 3)
    assert [c["verdict"] for c in p["claims"]] == ["reproduced", "reproduced"]  # all insert >= 50%; JP 46.7 < 60
    # JP slower than the others: the second claim is refuted
    for r in runs:
        if r.action_space != "joint_position":
            episodes[100 + r.id] = [_ep(success=True, first=20, offset=5.0)]
    p = disturbance_panel(runs, evals, episodes, edges=[0.0, 10.0, 20.0], recovered=0.5)
    assert [c["verdict"] for c in p["claims"]] == ["reproduced", "refuted"] and p["verdict"] == "refuted"
    # a run still training: pending, and it says which
    runs[0] = RunInfo(**{**runs[0].__dict__, "status": "running"})
    p = disturbance_panel(runs, evals, episodes, edges=[0.0, 10.0, 20.0], recovered=0.5)
    assert p["verdict"] == "pending" and any("run 1" in m and "running" in m for m in p["missing"])


def test_peg_offset_mean_std_over_seeds_and_ranking():
    runs = _runs(clearances=(2.0, 0.5))
    evals = _evals(runs, "peg_offset")
    rate = {"joint_position": [1.0, 0.5], "cartesian_impedance": [0.5, 0.5], "variable_impedance": [0.0, 0.5]}  # at offset 2.5

    def episodes_for(r, first):
        k = int(round(4 * first))  # 4 episodes per setting: k successes at 2.5 mm, none at 10 mm
        return [_ep(2.5, success=i < k) for i in range(4)] + [_ep(10.0) for _ in range(4)]

    episodes = {100 + r.id: episodes_for(r, rate[r.action_space][r.seed]) for r in runs}
    p = peg_offset_panel(runs, evals, episodes)
    jp = next(x for x in p["data"]["points"] if x["action_space"] == "joint_position" and x["clearance_mm"] == 2.0 and x["offset_mm"] == 2.5)
    assert jp["mean_success"] == 0.75 and jp["std_success"] == 0.25 and jp["runs"] == 2
    # mean over offsets and clearances: JP (0.75 + 0) / 2, CI 0.25, VCI 0.125; each falls with the offset
    assert [c["verdict"] for c in p["claims"]] == ["reproduced", "reproduced"]
    assert "JP 0.38, CI 0.25, VCI 0.12" in p["claims"][1]["why"]
    # VCI best: the ranking is refuted; JP better at 0.5 mm than at 2 mm: the first claim is refuted too
    rate["variable_impedance"] = [1.0, 1.0]
    episodes = {100 + r.id: episodes_for(r, rate[r.action_space][r.seed] if not (r.action_space == "joint_position" and r.clearance_mm == 0.5) else 1.0)
                for r in runs}
    p = peg_offset_panel(runs, evals, episodes)
    assert [c["verdict"] for c in p["claims"]] == ["refuted", "refuted"]
    assert "JP at 2.5 mm offset: 0.5 mm clearance 1.00 > 2 mm 0.75" in p["claims"][0]["why"]


def test_transfer_verdicts_flip_with_the_data():
    runs = _runs()
    evals = _evals(runs, "transfer")
    best = {"joint_position": 0.0, "cartesian_impedance": 1.0, "variable_impedance": 0.5}
    episodes = {100 + r.id: [_ep(success=i < 2 * best[r.action_space]) for i in range(2)] for r in runs}
    p = transfer_panel(runs, evals, episodes)
    assert [b["mean_success"] for b in p["data"]["bars"]] == [0.0, 1.0, 0.5]
    assert [c["verdict"] for c in p["claims"]] == ["reproduced", "reproduced"] and "real Franka" in p["note"]
    for r in runs:
        if r.action_space == "joint_position":
            episodes[100 + r.id] = [_ep(success=True), _ep(success=True)]
    p = transfer_panel(runs, evals, episodes)
    assert [c["verdict"] for c in p["claims"]] == ["refuted", "refuted"]
    # a physical failure counts as a failure even where the peg went in
    episodes[101] = [_ep(success=True, physical=False)] * 2
    assert transfer_panel(runs, evals, episodes)["data"]["bars"][0]["mean_success"] == 0.5


def test_learning_converged_is_the_mean_over_seeds_of_the_last_evaluation():
    runs = _runs(clearances=(2.0, 0.5))
    last = {}
    for r in runs:
        if r.clearance_mm == 2.0:
            last[r.id] = 1.0
        else:  # at 0.5 mm only JP converges; CI: 1 of 2 seeds at 1.0 (mean 0.5: not converged)
            last[r.id] = {"joint_position": 0.95, "cartesian_impedance": 1.0 if r.seed == 0 else 0.0, "variable_impedance": 0.0}[r.action_space]
    series = {r.id: {"env_steps": (np.array([1000, 2000]), np.array([0.0, last[r.id]])), "epoch": (np.array([5, 10]), np.array([0.0, last[r.id]]))}
              for r in runs}
    p = learning_panel(runs, series, converged=0.9, points=3)
    assert [c["verdict"] for c in p["claims"]] == ["reproduced", "reproduced"] and p["verdict"] == "reproduced"
    ci = next(g for g in p["data"]["groups"] if g["action_space"] == "cartesian_impedance" and g["clearance_mm"] == 0.5)
    assert ci["final"]["mean"] == 0.5 and ci["final"]["converged_runs"] == 1 and not ci["final"]["converged"]
    assert ci["env_steps"]["x"] == [0.0, 1000.0, 2000.0] and ci["env_steps"]["mean"][2] == 0.5 and ci["env_steps"]["std"][2] == 0.5
    # VCI converges at 0.5 mm too: "only joint position" is refuted
    for r in runs:
        if r.action_space == "variable_impedance":
            series[r.id] = {k: (x, np.array([0.0, 0.9])) for k, (x, _) in series[r.id].items()}
    assert [c["verdict"] for c in learning_panel(runs, series, converged=0.9)["claims"]] == ["reproduced", "refuted"]
    header, rows = panel_rows(learning_panel(runs, series, converged=0.9, points=3), {r.id: r.code for r in runs})
    assert header[:4] == ["action_space", "clearance_mm", "x_axis", "x"] and len(rows) == 6 * 2 * 3 and rows[0][-1] == "git:abc"


def test_q_desired_panel_marks_the_window():
    q = np.zeros((50, 2, 7))
    q[12:, 0, 1] = np.linspace(0, 0.5, 38)  # reacts from step 12
    active = np.zeros(50, dtype=bool)
    active[10:40] = True
    p = q_desired_panel([], {"run_id": 1, "evaluation_id": 2, "episode_id": 3, "disturbance_n": 20.0, "q_desired": q, "disturbance_active": active}, [])
    assert p["verdict"] == "shown" and p["data"]["window"] == [10, 40] and len(p["data"]["arms"]) == 2
    assert len(p["data"]["arms"][0]["joints"]) == 7 and p["data"]["steps"][0] == 1
    header, rows = panel_rows(p, {1: "git:abc"})
    flagged = [r for r in rows if r[1] == 0 and r[2] == 0]
    assert [r[0] for r in flagged if r[4]] == list(range(11, 41))  # steps 11-40 are the recorded frames 10-39
    assert q_desired_panel([], None, ["run 1 is running"])["verdict"] == "pending"
