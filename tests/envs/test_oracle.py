"""The task is feasible: a scripted oracle inserts the peg with every action space, in real physics."""

import numpy as np
import pytest

import envs
from envs.oracle import InsertionOracle

# The hole is a 32-gon: its corners lie this much outside the circle its flats touch (0.06 mm).
POLYGON_CORNER_M = (0.012 + 0.25e-3) * (1 / np.cos(np.pi / 32) - 1)


def run_oracle(env, seed, steps=400, **options):
    obs, info = env.reset(seed=seed)
    oracle = InsertionOracle(env, **options)
    oracle.reset()
    deepest = 0.0
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(oracle.act())
        deepest = max(deepest, info["penetration_mm"])
        if terminated or truncated:
            break
    return obs, reward, info, deepest, oracle


@pytest.mark.parametrize("clearance_mm", [2.0, 0.5])
@pytest.mark.parametrize("action_space", envs.ACTION_SPACES)
@pytest.mark.parametrize("seed", [0, 1])
def test_oracle_inserts_the_peg(make_env, action_space, clearance_mm, seed):
    env = make_env(action_space=action_space, clearance_mm=clearance_mm)
    obs, reward, info, deepest_mm, _ = run_oracle(env, seed)
    assert info["is_success"] and reward == 1.0
    # Contacts stay honest: the peg never sinks into the walls by half the clearance or more.
    assert deepest_mm < clearance_mm / 2
    # And the success is a real insertion: the tip is >= 35 mm down the hole and inside its wall.
    tip = obs["achieved_goal"][:3].astype(float)
    assert -deepest_mm / 1000 - 1e-4 <= tip[2] < 0.005
    assert np.hypot(tip[0], tip[1]) <= clearance_mm / 2000 + POLYGON_CORNER_M + deepest_mm / 1000 + 1e-5


def test_inserted_peg_rests_without_jitter_at_half_a_millimetre(make_env):
    env = make_env(action_space="cartesian_impedance", clearance_mm=0.5, terminate_on_success=False)
    obs, info = env.reset(seed=0)
    oracle = InsertionOracle(env)
    oracle.reset()
    history = []
    for _ in range(400):
        obs, reward, terminated, truncated, info = env.step(oracle.act())
        history.append((info["is_success"], info["penetration_mm"], obs["achieved_goal"].copy()))
    first = next(i for i, h in enumerate(history) if h[0])
    settled = history[first + 60 :]
    assert len(settled) > 100
    assert all(s for s, _, _ in settled)  # stays inserted
    assert max(p for _, p, _ in settled) < 0.125
    tips = np.array([g[:3] for _, _, g in settled])
    assert np.ptp(tips, axis=0).max() < 2e-4  # at rest: the tip moves less than 0.2 mm over 2+ s
    speeds = np.abs(env.unwrapped._states[0].qd)
    assert speeds.max() < 0.05


def test_peg_held_in_front_of_the_hole_never_succeeds(make_env):
    env = make_env(action_space="cartesian_impedance", clearance_mm=2.0)
    env.reset(seed=1)
    oracle = InsertionOracle(env, insert=False)  # hold the peg coaxial, 15 mm in front of the opening
    oracle.reset()
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(oracle.act())
        assert not info["is_success"] and reward == 0.0
    assert abs(obs["achieved_goal"][2] - 0.055) < 0.002  # it did get there, and it is aligned
    assert np.hypot(*obs["achieved_goal"][:2]) < 0.001


@pytest.mark.parametrize("action_space", ["joint_position", "cartesian_impedance"])
def test_oracle_inserts_under_the_real_safe_profile(make_env, action_space):
    env = make_env(action_space=action_space, clearance_mm=2.0, controller_profile="real_safe")
    _, _, info, deepest_mm, _ = run_oracle(env, seed=0)
    assert info["is_success"]
    assert deepest_mm < 1.0


@pytest.mark.parametrize("action_space", ["cartesian_impedance", "variable_impedance"])
def test_oracle_inserts_with_a_fixed_orientation_at_half_a_millimetre(make_env, action_space):
    env = make_env(action_space=action_space, clearance_mm=0.5, cartesian_orientation="fixed")
    _, _, info, deepest_mm, _ = run_oracle(env, seed=2)
    assert info["is_success"]
    assert deepest_mm < 0.25


def _pushed(make_env, action_space: str, seed: int, push_steps: int, settle_steps: int = 10):
    """An oracle insertion at 0.5 mm with ``push_steps`` of the hardest sideways push once inserted; it ends
    ``settle_steps`` steps after the push (or after the first insertion if there is none)."""
    env = make_env(action_space=action_space, clearance_mm=0.5, terminate_on_success=False)
    env.reset(seed=seed)
    oracle = InsertionOracle(env, side_push_steps=push_steps)
    oracle.reset()
    inserted_steps = after = 0
    for _ in range(400):
        _, _, _, _, info = env.step(oracle.act())
        inserted_steps += info["is_success"]
        after += oracle.pushed_steps == push_steps and inserted_steps > 0
        if after > settle_steps:
            break
    return info, oracle, inserted_steps


def test_hardest_joint_position_push_at_half_a_millimetre_is_caught_by_the_physical_rule(make_env):
    """The penetration probe (scripts/penetration_probe.py) as a test. Joint position control's hardest push:
    every set-point at its rate limit along the direction that moves the peg sideways, a lead of centimetres
    at the end-effector. It sinks the peg deeper into the wall than half the clearance (measured 0.33 mm on
    seed 1): still 'inserted' by the goal distance, but not a physical success. The same episode inserted
    gently is one."""
    gentle, _, _ = _pushed(make_env, "joint_position", seed=1, push_steps=0)
    assert gentle["is_success"] and gentle["is_physical_success"]
    assert gentle["max_penetration_inserted_mm"] < 0.05
    pushed, oracle, inserted_steps = _pushed(make_env, "joint_position", seed=1, push_steps=30)
    assert oracle.pushed_steps == 30 and oracle.push_lead_mm > 30.0  # centimetres per step
    assert inserted_steps > 30  # inserted all through the push
    assert pushed["max_penetration_inserted_mm"] > 0.25  # deeper than half of the 0.5 mm clearance
    assert pushed["max_penetration_mm"] >= pushed["max_penetration_inserted_mm"]
    assert pushed["is_success"] and not pushed["is_physical_success"]


def test_hardest_cartesian_push_at_half_a_millimetre_stays_physical(make_env):
    """Cartesian impedance's largest lead (10 mm) pushing sideways in the hole: the contact gives way by
    hundredths of a millimetre (measured 0.014-0.023 mm), well inside the rule."""
    pushed, oracle, _ = _pushed(make_env, "cartesian_impedance", seed=1, push_steps=30)
    assert oracle.pushed_steps == 30 and abs(oracle.push_lead_mm - 10.0) < 1e-9
    assert 0.0 < pushed["max_penetration_inserted_mm"] < 0.25
    assert pushed["is_physical_success"]


def test_the_home_meeting_pose_is_the_same_in_every_episode_and_still_inserts(make_env):
    env = make_env(action_space="joint_position", clearance_mm=2.0)
    poses = []
    for seed in (0, 1):
        env.reset(seed=seed)
        start, home = InsertionOracle(env), InsertionOracle(env, meeting="home")
        start.reset()
        home.reset()
        poses.append((start._meeting_pos.copy(), home._meeting_pos.copy(), home._meeting_rot.copy()))
    (s0, h0, r0), (s1, h1, r1) = poses
    assert np.linalg.norm(s0 - s1) > 1e-3  # halfway between the starts: moves with them
    np.testing.assert_allclose(h0, h1, atol=1e-9)  # a function of nothing
    np.testing.assert_allclose(r0, r1, atol=1e-9)
    _, _, info, _, _ = run_oracle(env, 2, meeting="home", joint_lead="full")
    assert info["is_success"]


def test_the_full_joint_lead_asks_for_the_whole_linearised_step(make_env):
    env = make_env(action_space="joint_position", clearance_mm=2.0)
    env.reset(seed=0)
    rate, full = InsertionOracle(env, meeting="home"), InsertionOracle(env, meeting="home", joint_lead="full")
    rate.reset()
    full.reset()
    q = env.unwrapped._states[0].q
    ctrl = env.unwrapped.controllers[0]
    lead = lambda a: np.abs(ctrl.target_from_action(a[:7], q) - q).max()  # noqa: E731
    assert lead(rate.act()) <= ctrl.dq_max + 1e-9 < lead(full.act())  # rate: at most one set-point step ahead


@pytest.mark.parametrize("clearance_mm", [2.0, 0.5])
def test_the_smooth_insertion_rule_inserts_without_a_latch(make_env, clearance_mm):
    env = make_env(action_space="cartesian_impedance", clearance_mm=clearance_mm)
    _, _, info, _, _ = run_oracle(env, 1, meeting="home", insertion="smooth")
    assert info["is_success"] and info["is_physical_success"]


@pytest.mark.parametrize("kwargs, field", [({"meeting": "middle"}, "meeting"), ({"joint_lead": "half"}, "joint_lead"),
                                           ({"insertion": "push"}, "insertion")])
def test_bad_oracle_options_name_the_field(make_env, kwargs, field):
    with pytest.raises(ValueError, match=field):
        InsertionOracle(make_env(action_space="joint_position"), **kwargs)
