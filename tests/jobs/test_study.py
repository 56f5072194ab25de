"""Study definitions: the built-ins are valid and of the sizes they say; overrides merge; every bad input is
an error naming its field."""

import json
from pathlib import Path

import pytest

from jobs.config import TrainConfig
from jobs.evaluation import MAX_EPISODES, EvaluationConfig
from jobs.study import StudyError, merge, plan
from jobs.vocabulary import STUDY_NAMES


def test_built_in_definitions_are_valid_with_the_papers_grid():
    paper = plan("paper", max_runs=1000)
    assert len(paper.runs) == 3 * 2 * 4 and {r.preset for r in paper.runs} == {"paper"}
    assert {(r.action_space, r.clearance_mm) for r in paper.runs} == {
        (s, c) for s in ("joint_position", "cartesian_impedance", "variable_impedance") for c in (2.0, 0.5)}
    by_panel = {e.panel: e for e in paper.evaluations}
    assert by_panel["disturbance"].config["kind"] == "disturbance_recovery"
    assert (by_panel["disturbance"].config["episodes"], by_panel["disturbance"].config["cycles"]) == (60, 3)
    assert by_panel["peg_offset"].config["settings"] == [2.5, 5.0, 10.0] and by_panel["peg_offset"].config["episodes"] == 50
    assert by_panel["transfer"].only == {"clearance_mm": [2.0]}
    # transfer only on the 12 runs at 2 mm: 24 + 24 + 12 evaluations
    assert paper.evaluation_jobs == 60
    assert paper.evaluation_episodes == 24 * 180 + 24 * 150 + 12 * 50
    for name in STUDY_NAMES:
        p = plan(name, max_runs=1000)
        assert {e.panel for e in p.evaluations} == {"disturbance", "peg_offset", "transfer"}, name


def test_overrides_merge_table_by_table_and_null_removes():
    p = plan("smoke", {"grid": {"seed": [0, 1]}, "run": {"total_timesteps": 120}, "evaluations": {"transfer": None, "peg_offset": {"episodes": 3}}},
             max_runs=100)
    assert len(p.runs) == 12 and {r.total_timesteps for r in p.runs} == {120}
    assert {e.panel for e in p.evaluations} == {"disturbance", "peg_offset"}
    assert next(e for e in p.evaluations if e.panel == "peg_offset").config["episodes"] == 3
    assert next(e for e in p.evaluations if e.panel == "peg_offset").config["settings"] == [2.5, 5.0, 10.0]  # kept
    assert merge({"a": {"b": 1, "c": 2}}, {"a": {"c": None, "d": 3}}) == {"a": {"b": 1, "d": 3}}


@pytest.mark.parametrize(
    "overrides, loc",
    [
        ({"colour": "red"}, ["colour"]),
        ({"grid": {"sed": [1]}}, ["grid", "sed"]),
        ({"grid": {"seed": []}}, ["grid", "seed"]),
        ({"grid": {"seed": list(range(50))}}, ["grid"]),  # 300 runs > max_runs
        ({"run": {"clearance": 3}}, ["run", "clearance"]),
        ({"run": {"preset": "fast"}}, ["run", "preset"]),
        ({"run": {"seed": 4}}, ["grid", "seed"]),  # in both
        ({"evaluations": {"peg_offset": {"episodes": 0}}}, ["evaluations", "peg_offset", "episodes"]),
        ({"evaluations": {"peg_offset": {"settings": [60.0]}}}, ["evaluations", "peg_offset"]),
        ({"evaluations": {"standard": {"episodes": 3}}}, ["evaluations", "standard"]),
        ({"evaluations": {"transfer": {"only": {"curriculum": ["none"]}}}}, ["evaluations", "transfer", "only", "curriculum"]),
        ({"evaluations": {"disturbance": {"episodes": 1000, "cycles": 100}}}, ["evaluations"]),
        ({"report": {"disturbance_bins_mm": [10.0, 5.0]}}, ["report"]),
        ({"name": "other"}, ["name"]),
        # a study's evaluations judge on starts of their own, never on those that picked the best model
        ({"evaluations": {"peg_offset": {"seed": 1_000_000}}}, ["evaluations", "peg_offset", "seed"]),
        ({"evaluations": {"peg_offset": {"seed": 999_990, "episodes": 20}}}, ["evaluations", "peg_offset", "seed"]),
        ({"grid": {"seed": [2000]}}, ["evaluations"]),  # run seed 2000 evaluates on 3,000,000 + its episodes
        # run_for: options for some runs, located at the table that gives them
        ({"run_for": [{"only": {}, "set": {"bc_weight": 1.0}}]}, ["run_for", 0, "only"]),
        ({"run_for": [{"only": {"action_space": ["joint_position"]}, "set": {}}]}, ["run_for", 0, "set"]),
        ({"run_for": [{"only": {"bc_weight": [1.0]}, "set": {"q_filter": False}}]}, ["run_for", 0, "only", "bc_weight"]),
        ({"run_for": [{"only": {"action_space": ["joint_position"]}, "set": {"seed": 3}}]}, ["run_for", 0, "set", "seed"]),
        ({"run_for": [{"only": {"action_space": ["joint_position"]}, "set": {"preset": "fast"}}]}, ["run_for", 0, "set", "preset"]),
        ({"run_for": [{"only": {"action_space": ["joint_position"]}, "set": {"colour": 1}}]}, ["run_for", 0, "set", "colour"]),
        ({"run": {"demonstrations": 2}, "run_for": [{"only": {"clearance_mm": [2.0]}, "set": {"q_filter": True}},
                                                    {"only": {"action_space": ["joint_position"]}, "set": {"demo_batch_share": 5.0}}]},
         ["run_for", 1, "set", "demo_batch_share"]),
        # an override's error at the table that gave that override, wherever the preset keeps it
        ({"run_for": [{"only": {"action_space": ["joint_position"]}, "set": {"overrides": {"learning_rate_final": -1.0}}}]},
         ["run_for", 0, "set", "overrides", "learning_rate_final"]),
        ({"run": {"overrides": {"gamma": 7.0}},
          "run_for": [{"only": {"action_space": ["joint_position"]}, "set": {"overrides": {"learning_rate_final": 1e-4}}}]},
         ["run", "overrides", "gamma"]),
    ],
)
def test_bad_overrides_name_the_field(overrides, loc):
    with pytest.raises(StudyError) as info:
        plan("smoke", overrides, max_runs=100)
    assert info.value.errors[0]["loc"][: len(loc)] == loc, info.value.errors


def test_run_for_gives_some_runs_their_own_options():
    p = plan("smoke", {"run": {"demonstrations": 2, "demo_batch_share": 0.5, "bc_weight": 5.0},
                       "run_for": [{"only": {"action_space": ["joint_position"]}, "set": {"bc_weight": 0.0, "joint_residual": True}},
                                   {"only": {"action_space": ["joint_position"], "clearance_mm": [0.5]}, "set": {"bc_weight": 2.0}}]},
             max_runs=100)
    got = {(r.action_space, r.clearance_mm): (r.bc_weight, r.joint_residual, r.demo_batch_share) for r in p.runs}
    assert got == {
        ("joint_position", 2.0): (0.0, True, 0.5),
        ("joint_position", 0.5): (2.0, True, 0.5),  # the later table wins the key it shares
        **{(s, c): (5.0, False, 0.5) for s in ("cartesian_impedance", "variable_impedance") for c in (2.0, 0.5)},
    }
    # An override replaces the list whole; null removes it.
    assert {r.bc_weight for r in plan("smoke", {"run": {"demonstrations": 2, "demo_batch_share": 0.5, "bc_weight": 5.0},
                                                "run_for": None}, max_runs=100).runs} == {5.0}


def test_a_run_for_tables_overrides_merge_with_the_runs():
    """A table that anneals one space's learning rate keeps the overrides the study gives every run."""
    p = plan("smoke", {"run": {"overrides": {"gamma": 0.9, "learning_rate": 3e-4}},
                       "run_for": [{"only": {"action_space": ["joint_position"]}, "set": {"overrides": {"learning_rate_final": 1e-4,
                                                                                                       "learning_rate": 1e-3}}}]},
             max_runs=100)
    got = {r.action_space: (r.overrides.gamma, r.overrides.learning_rate, r.overrides.learning_rate_final) for r in p.runs}
    assert got == {"joint_position": (0.9, 1e-3, 1e-4),  # the table wins the key it shares, keeps the others
                   "cartesian_impedance": (0.9, 3e-4, None), "variable_impedance": (0.9, 3e-4, None)}


def test_paper_reduced_runs_the_recipe_preset_the_options_its_2mm_half_ran_with():
    """The study's runs are the recipe preset's (jobs/presets/recipe.toml), which holds what sessions 16-19 gave
    the study as tables over the demos preset: each run's options are the ones its 2 mm half ran with (read from
    that half's bundle, docs/results/paper-reduced/bundles/session19-study.tar.gz), but for the preset's name and
    joint position's learning-rate switch (session 19-20). The 2 mm runs are queued first."""
    import tarfile

    bundle = Path(__file__).parents[2] / "docs" / "results" / "paper-reduced" / "bundles" / "session19-study.tar.gz"
    with tarfile.open(bundle) as tar:
        ran = [json.load(tar.extractfile(f"files/runs/{i}/config.json"))["config"] for i in range(1, 7)]
    runs = plan("paper-reduced", max_runs=100).runs
    assert [r.clearance_mm for r in runs] == [2.0] * 6 + [0.5] * 6 and {r.preset for r in runs} == {"recipe"}
    now = {(r.action_space, r.seed): r.model_dump(mode="json") for r in runs if r.clearance_mm == 2.0}
    assert len(ran) == len(now) == 6
    for stored in ran:
        then = TrainConfig.model_validate(stored).model_dump(mode="json")  # every option given: the demos preset adds none
        expected = {**then, "preset": "recipe"}
        if then["action_space"] == "joint_position":
            assert then["overrides"]["learning_rate_final"] is None  # a constant rate, then
            expected["overrides"] = {**then["overrides"], "learning_rate_final": 3e-4, "learning_rate_final_at": 0.9}
        assert now[(then["action_space"], then["seed"])] == expected


def test_paper_reduced_trains_joint_position_at_half_a_millimetre_as_its_measured_runs_did():
    """Joint position's 0.5 mm runs are the clearance-curriculum run that reached the goal at seed 1 (session 30,
    its bundle docs/results/session30/bundles/session30-run1.tar.gz; session 28's seed-0 twin), option for option;
    the Cartesian spaces' 0.5 mm runs keep the preset's options."""
    import tarfile

    bundle = Path(__file__).parents[2] / "docs" / "results" / "session30" / "bundles" / "session30-run1.tar.gz"
    with tarfile.open(bundle) as tar:
        ran = json.load(tar.extractfile("files/runs/1/config.json"))["config"]
    runs = {(r.action_space, r.clearance_mm, r.seed): r for r in plan("paper-reduced", max_runs=100).runs}
    assert runs[("joint_position", 0.5, 1)].model_dump(mode="json") == TrainConfig.model_validate(ran).model_dump(mode="json")
    seed0 = runs[("joint_position", 0.5, 0)]
    assert (seed0.clearance_mm_start, seed0.clearance_switch_at, seed0.physical_reward, seed0.total_timesteps) == (2.0, 0.6, True, 140_000)
    for space in ("cartesian_impedance", "variable_impedance"):
        assert runs[(space, 0.5, 0)].clearance_mm_start is None and not runs[(space, 0.5, 0)].physical_reward
    assert runs[("joint_position", 2.0, 0)].clearance_mm_start is None and not runs[("joint_position", 2.0, 0)].physical_reward


def test_unknown_definition():
    with pytest.raises(StudyError, match="must be one of"):
        plan("papers", max_runs=100)


def test_disturbance_recovery_config():
    c = EvaluationConfig(run_id=1, kind="disturbance_recovery", settings=[40.0], episodes=60, cycles=3)
    assert c.episodes_per_setting == 180 and c.total_episodes == 180 and c.ends_at_success
    assert not EvaluationConfig(run_id=1, kind="disturbance", settings=[40.0]).ends_at_success
    with pytest.raises(ValueError, match="settings must list the forces"):
        EvaluationConfig(run_id=1, kind="disturbance_recovery")
    with pytest.raises(ValueError, match=f"at most {MAX_EPISODES}"):
        EvaluationConfig(run_id=1, kind="peg_offset", settings=[1.0, 2.0, 3.0], episodes=1000, cycles=10)


def test_the_papers_studies_refuse_episodes_shorter_than_the_oracle_needs():
    # the fast preset's 200 steps: the joint-position oracle needs up to 233 (2 mm) and 341 (0.5 mm)
    with pytest.raises(StudyError, match="needs up to 233 steps") as info:
        plan("paper-reduced", {"preset": "fast"}, max_runs=100)
    assert info.value.errors[0]["loc"] == ["preset"] and info.value.errors[0]["input"] == "fast"
    # the Cartesian spaces fit in 200 steps in simulation, but not the transfer's real_safe profile (230-240)
    with pytest.raises(StudyError, match=r"cartesian_impedance at 2 mm \(real_safe\) needs up to 230"):
        plan("paper-reduced", {"preset": "fast", "grid": {"action_space": ["cartesian_impedance"]}}, max_runs=100)
    assert len(plan("paper-reduced", {"preset": "fast", "grid": {"action_space": ["cartesian_impedance"]},
                                      "evaluations": {"transfer": None}}, max_runs=100).runs) == 4
    assert len(plan("smoke", max_runs=100).runs) == 6  # the smoke study's 30-step episodes: nothing to compare
    assert all(e.config["seed"] == 3_000_000 for e in plan("paper", max_runs=100).evaluations)
