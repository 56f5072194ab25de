"""The domain's configs: run names tell apart runs that differ only in a non-default option."""

import pytest

from jobs.config import TrainConfig, run_name

BASE = {"action_space": "joint_position", "clearance_mm": 2.0, "seed": 0, "preset": "fast"}


@pytest.mark.parametrize("changes, name", [
    ({}, "joint_position-2mm-fast-seed0"),
    ({"demonstrations": 10}, "joint_position-2mm-fast-seed0-demos10"),
    ({"curriculum": "start_spread"}, "joint_position-2mm-fast-seed0-curr-start_spread"),
    ({"joint_target": "delta"}, "joint_position-2mm-fast-seed0-delta-targets"),
    ({"action_space": "cartesian_impedance", "joint_target": "delta"}, "cartesian_impedance-2mm-fast-seed0"),  # ignored there
    ({"action_space": "cartesian_impedance", "cartesian_orientation": "fixed"}, "cartesian_impedance-2mm-fast-seed0-ori-fixed"),
    ({"initial_offset": 0.05, "clearance_mm": 0.5}, "joint_position-0.5mm-fast-seed0-spread0.05"),
    ({"disturbance_n": 5.0, "peg_offset_mm": 2.0}, "joint_position-2mm-fast-seed0-push5N-pegoff2mm"),
    ({"overrides": {"net_arch_pi": [128, 128]}}, "joint_position-2mm-fast-seed0-ov-net_arch_pi128x128"),
    # each override given, in SacOverrides' order whatever the request's
    ({"overrides": {"learning_rate_final": 1e-4, "learning_rate": 1e-3, "goal_selection_strategy": "future"}},
     "joint_position-2mm-fast-seed0-ov-learning_rate0.001-learning_rate_final0.0001-goal_selection_strategyfuture"),
])
def test_run_names_mark_every_option_away_from_its_default(changes, name):
    config = TrainConfig(**{**BASE, **changes}).model_dump(mode="json")  # as stored
    assert run_name(config) == name
    assert run_name({**BASE, **changes}) == name  # a partial dict: the defaults are implied


def test_a_copy_with_changes_is_validated_and_its_env_config_follows():
    config = TrainConfig(**BASE)
    wider = config.model_copy(update={"clearance_mm": 0.5, "initial_offset": 0.05})
    assert (wider.env_config().clearance_mm, wider.env_config().initial_offset) == (0.5, 0.05)
    assert config.env_config().clearance_mm == 2.0  # the original is untouched
    with pytest.raises(ValueError, match="clearance_mm"):
        config.model_copy(update={"clearance_mm": -1.0})
    assert config.model_copy() == config


# The recipe preset (jobs/presets/recipe.toml): run options by action space, each one the run may give itself.
RECIPE = {"clearance_mm": 2.0, "seed": 0, "preset": "recipe"}
RECIPE_SHARED = {"demonstrations": 100, "demo_batch_share": 0.5, "demo_starts": 0.25, "critic_layer_norm": True,
                 "normalize_observations": True}


def test_the_recipe_preset_gives_each_action_space_its_options():
    jp = TrainConfig(**RECIPE, action_space="joint_position")
    assert {k: getattr(jp, k) for k in RECIPE_SHARED} == RECIPE_SHARED
    assert (jp.bc_weight, jp.bc_pretrain_steps, jp.dagger_rounds, jp.joint_residual, jp.total_timesteps) == (0.0, 0, 0, True, None)
    assert (jp.overrides.learning_rate_final, jp.overrides.learning_rate_final_at) == (3e-4, 0.9)
    assert jp.resolved_preset().budget.total_timesteps == 150_000
    for space in ("cartesian_impedance", "variable_impedance"):
        c = TrainConfig(**RECIPE, action_space=space)
        assert {k: getattr(c, k) for k in RECIPE_SHARED} == RECIPE_SHARED
        assert (c.bc_weight, c.q_filter, c.bc_pretrain_steps, c.dagger_rounds, c.dagger_episodes) == (20.0, False, 10_000, 4, 25)
        assert (c.total_timesteps, c.overrides.learning_rate_final, c.overrides.learning_rate_final_at) == (60_000, 1e-4, None)
    # the demos preset underneath: the same episodes, discount and optimiser, no run options of its own
    assert TrainConfig(**RECIPE, action_space="joint_position").resolved_preset().settings()["sac"]["gamma"] == 0.98
    assert TrainConfig(**{**RECIPE, "preset": "demos"}, action_space="joint_position").demonstrations == 0


def test_a_run_of_the_recipe_preset_gives_its_own_options_over_the_presets():
    c = TrainConfig(**RECIPE, action_space="joint_position", demonstrations=50, joint_residual=False,
                    overrides={"learning_rate_final": 1e-4, "gamma": 0.95, "learning_rate_final_at": None})
    assert (c.demonstrations, c.joint_residual, c.demo_batch_share) == (50, False, 0.5)
    # overrides merge key by key: the run's win, None leaves the preset's
    assert (c.overrides.learning_rate_final, c.overrides.learning_rate_final_at, c.overrides.gamma) == (1e-4, 0.9, 0.95)
    # a budget of its own replaces the preset's, in either unit
    assert (TrainConfig(**RECIPE, action_space="variable_impedance", epochs=10).total_timesteps) is None
    assert TrainConfig(**RECIPE, action_space="variable_impedance", total_timesteps=5_000).total_timesteps == 5_000
    # as stored and read back: the same config (every option is given then)
    stored = c.model_dump(mode="json")
    assert TrainConfig.model_validate(stored) == c and stored["preset"] == "recipe"
    assert run_name(stored).startswith("joint_position-2mm-recipe-seed0-demos50-share0.5-dstarts0.25-ln-norm-ov-")


def test_a_recipe_run_that_breaks_a_rule_is_told_which_options_are_the_presets():
    with pytest.raises(ValueError, match=r"demo_batch_share=0.5 needs demonstrations > 0") as err:
        TrainConfig(**RECIPE, action_space="cartesian_impedance", demonstrations=0)
    assert "the recipe preset gives a cartesian_impedance run demonstrations=100, demo_batch_share=0.5" in str(err.value)
    # with each of the preset's options that needs demonstrations set off as well, it is a run without them
    plain = TrainConfig(**RECIPE, action_space="cartesian_impedance", demonstrations=0, demo_batch_share=0.0, demo_starts=0.0,
                        bc_weight=0.0, bc_pretrain_steps=0, dagger_rounds=0)
    assert plain.demonstrations == 0 and plain.critic_layer_norm


def test_a_preset_file_takes_a_base_and_refuses_run_options_it_cannot_give(tmp_path, monkeypatch):
    import jobs.config as config

    good = tmp_path / "mine.toml"
    good.write_text('base = "fast"\ndescription = "fast with gamma 0.9"\n[sac]\ngamma = 0.9\n[run]\ndemonstrations = 5\n')
    p = config.load_preset_file(good)
    fast = config.load_preset("fast")
    assert (p.name, p.sac.gamma, p.sac.learning_rate, p.env, p.budget) == ("mine", 0.9, fast.sac.learning_rate, fast.env, fast.budget)
    assert p.run == {"demonstrations": 5} and p.description == "fast with gamma 0.9"
    for bad_run, field in [("seed = 3", "'seed'"), ("preset = \"fast\"", "'preset'"), ("demonstration = 5", "'demonstration'")]:
        bad = tmp_path / "bad.toml"
        bad.write_text(f'base = "fast"\ndescription = "x"\n[run]\n{bad_run}\n')
        with pytest.raises(ValueError, match=f"run: {field} is not a run option a preset can give"):
            config.load_preset_file(bad)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text('base = "fastest"\ndescription = "x"\n')
    with pytest.raises(ValueError, match=r"base must be one of .* \(got 'fastest'\)"):
        config.load_preset_file(unknown)
    # a base that leads back to the file itself
    monkeypatch.setattr(config, "PRESET_DIR", tmp_path)
    monkeypatch.setattr(config, "PRESET_NAMES", ("fast", "paper"))
    (tmp_path / "fast.toml").write_text('base = "paper"\ndescription = "x"\n')
    (tmp_path / "paper.toml").write_text('base = "fast"\ndescription = "x"\n')
    with pytest.raises(ValueError, match="its bases form a cycle"):
        config.load_preset_file(tmp_path / "fast.toml")


def test_every_presets_run_options_make_a_valid_run_in_every_action_space():
    from envs.config import ACTION_SPACES
    from jobs.vocabulary import PRESET_NAMES

    for name in PRESET_NAMES:
        for space in ACTION_SPACES:
            TrainConfig(action_space=space, clearance_mm=2.0, seed=0, preset=name)
