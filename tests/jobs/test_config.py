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
