"""The environment through its gymnasium interface, with real PyBullet physics."""
import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs.assets import EE_LINK, TOOL_LINK
from envs.controllers import CONTROLLER_LIMITS
from envs.dual_arm_env import ARM_OBS_DIM, ARM_OBS_LAYOUT, PROFILES, Q_HOME, Q_SCALE


@pytest.mark.parametrize("action_space", envs.ACTION_SPACES)
def test_check_env_passes(make_env, action_space):
    env = make_env(action_space=action_space)
    check_env(env.unwrapped, skip_render_check=True)
    dims = {"joint_position": 14, "cartesian_impedance": 12, "variable_impedance": 24}
    assert env.action_space.shape == (dims[action_space],)
    assert env.observation_space["observation"].shape == (56,)
    assert env.spec.max_episode_steps == 400


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"action_space": "torque"}, "action_space must be one of ['joint_position', 'cartesian_impedance', 'variable_impedance'] (got 'torque')"),
        ({"clearance_mm": 0}, "clearance_mm must be a number > 0 and <= 10 (got 0)"),
        ({"clearance_mm": -1}, "clearance_mm must be a number > 0 and <= 10 (got -1)"),
        ({"clearance_mm": 10.5}, "clearance_mm must be a number > 0 and <= 10 (got 10.5)"),
        ({"clearance_mm": float("nan")}, "clearance_mm must be a number > 0 and <= 10 (got nan)"),
        ({"clearance_mm": "2"}, "clearance_mm must be a number > 0 and <= 10 (got '2')"),
        ({"initial_offset": -0.1}, "initial_offset must be a number >= 0 and <= 1 (got -0.1)"),
        ({"disturbance_n": -5}, "disturbance_n must be a number >= 0 and <= 1000 (got -5)"),
        ({"peg_offset_mm": -2}, "peg_offset_mm must be a number >= 0 and <= 50 (got -2)"),
        ({"controller_profile": "real"}, "controller_profile must be one of ['sim', 'real_safe'] (got 'real')"),
        ({"record": 1}, "record must be true or false (got 1)"),
        ({"clearence_mm": 2}, "unknown option(s) ['clearence_mm']"),
        ({"joint_target": "relative"}, "joint_target must be one of ['absolute', 'delta'] (got 'relative')"),
    ],
)
def test_bad_options_raise_value_error_naming_option_value_and_rule(options, message):
    with pytest.raises(ValueError) as err:
        gym.make(envs.ENV_ID, **options)
    assert message in str(err.value)


def test_bad_reset_options_raise_and_the_env_stays_usable(make_env):
    env = make_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"disturbance_n must be a number >= 0 and <= 1000 \(got -1\)"):
        env.reset(options={"disturbance_n": -1})
    with pytest.raises(ValueError, match=r"reset option\(s\) \['clearance_mm'\] not allowed"):
        env.reset(options={"clearance_mm": 1.0})
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_bad_actions_are_rejected(make_env):
    env = make_env(action_space="cartesian_impedance")
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.zeros(12))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(12,\)"):
        env.step(np.zeros(14))
    with pytest.raises(ValueError, match="action must be finite"):
        env.step(np.full(12, np.nan))


def _rollout(env, seed, actions, options=None):
    obs, _ = env.reset(seed=seed, options=options)
    out = [obs["observation"].copy()]
    for a in actions:
        obs, *_ = env.step(a)
        out.append(obs["observation"].copy())
    return np.array(out)


@pytest.mark.parametrize("action_space", ["joint_position", "cartesian_impedance"])
def test_same_seed_and_actions_give_identical_observations(make_env, action_space):
    env_a = make_env(action_space=action_space)
    env_b = make_env(action_space=action_space)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(60, env_a.action_space.shape[0]))
    first = _rollout(env_a, 7, actions)
    # A second env instance, and the first one again after an unrelated episode.
    second = _rollout(env_b, 7, actions)
    _rollout(env_a, 99, actions[::-1])
    third = _rollout(env_a, 7, actions)
    assert np.array_equal(first, second)
    assert np.array_equal(first, third)
    # And the seed matters.
    assert not np.array_equal(first, _rollout(env_b, 8, actions))


def test_home_pose_points_the_end_effectors_at_each_other(make_env):
    env = make_env(initial_offset=0.0)
    env.reset(seed=0)
    u = env.unwrapped
    (s_peg, s_hole) = u._states
    assert np.allclose(s_peg.q, Q_HOME[0]) and np.allclose(s_hole.q, Q_HOME[1])
    gap = s_hole.ee_pos - s_peg.ee_pos
    distance = np.linalg.norm(gap)
    assert 0.3 < distance < 0.4
    # Approach axes (end-effector z) point at each other within 12 degrees (measured: 10.9; each is
    # tilted 6 degrees up, and the end-effectors sit 5 cm apart sideways).
    assert np.dot(s_peg.ee_rot[:, 2], gap / distance) > np.cos(np.radians(12))
    assert np.dot(s_hole.ee_rot[:, 2], -gap / distance) > np.cos(np.radians(12))
    assert np.dot(s_peg.ee_rot[:, 2], s_hole.ee_rot[:, 2]) < -0.97


def test_initial_offset_is_a_fraction_of_each_joints_initial_value(make_env):
    env = make_env(initial_offset=0.1)
    u = env.unwrapped
    deviations = []
    for seed in range(20):
        env.reset(seed=seed)
        for arm, state in zip(u.arms, u._states):
            dev = state.q - arm.q_home
            assert np.all(np.abs(dev) <= 0.1 * np.abs(arm.q_home) + 1e-9)
            deviations.append(dev / np.where(arm.q_home == 0, 1, arm.q_home))
    deviations = np.array(deviations)
    # Joints with a non-zero initial value spread over most of +-10%; joint 3 (q_init = 0) never moves.
    assert deviations[:, [0, 1, 3, 4, 5, 6]].max() > 0.08 and deviations[:, [0, 1, 3, 4, 5, 6]].min() < -0.08
    assert np.all(deviations[:, 2] == 0)


def test_jacobian_matches_finite_differences_in_the_world_frame(make_env):
    env = make_env()
    env.reset(seed=3)
    u = env.unwrapped
    client = u.sim.client
    for arm in u.arms:
        q0 = u._states[u.arms.index(arm)].q.copy()
        jac = arm.dynamics(q0).jacobian
        eps = 1e-3  # pybullet's link positions carry float32 precision: a smaller step is noise
        numeric = np.zeros((3, 7))
        for j in range(7):
            pos = []
            for sign in (1, -1):
                q = q0.copy()
                q[j] += sign * eps
                arm.reset(q)
                pos.append(np.array(client.getLinkState(arm.body, EE_LINK, computeForwardKinematics=1)[4]))
            numeric[:, j] = (pos[0] - pos[1]) / (2 * eps)
        arm.reset(q0)
        assert np.allclose(jac[:3], numeric, atol=1e-4)
        # The unrotated (base-frame) Jacobian would not match: the bases are turned 90 degrees.
        assert not np.allclose(arm.base_rot.T @ jac[:3], numeric, atol=1e-2)


def test_compute_reward_is_vectorised_and_stateless(make_env):
    env = make_env()
    obs, _ = env.reset(seed=0)
    compute_reward = env.unwrapped.compute_reward
    desired = np.tile(obs["desired_goal"], (5, 1))
    achieved = desired.copy()
    achieved[1, [2, 5]] += 0.004  # 4 mm short of the bottom, 8 mm in all: still a success
    achieved[2, [2, 5]] += 0.006  # 6 mm short, 12 mm in all: not
    achieved[3] = obs["achieved_goal"]
    achieved[4, 0] += 0.011
    rewards = compute_reward(achieved, desired, [{}] * 5)
    assert rewards.shape == (5,)
    assert rewards.tolist() == [1.0, 1.0, 0.0, 0.0, 0.0]
    assert [compute_reward(a, d, {}) for a, d in zip(achieved, desired)] == rewards.tolist()
    for _ in range(5):
        env.step(env.action_space.sample())
    assert np.array_equal(compute_reward(achieved, desired, None), rewards)


def test_disturbance_pushes_the_peg_from_step_10_to_40(make_env):
    env = make_env(action_space="cartesian_impedance")
    zero = np.zeros(env.action_space.shape)
    tips = {}
    for force in (0.0, 60.0):
        obs, info = env.reset(seed=5, options={"disturbance_n": force})
        active, goals = [], [obs["achieved_goal"]]
        for _ in range(60):
            obs, _, _, _, info = env.step(zero)
            active.append(info["disturbance_active"])
            goals.append(obs["achieved_goal"])
        tips[force] = np.array(goals)
        if force:
            assert np.isclose(np.linalg.norm(info["disturbance_force_n"]), force)
            assert active == [10 <= t < 40 for t in range(60)]
        else:
            assert not any(active) and info["disturbance_force_n"] == (0.0, 0.0, 0.0)
    shift = np.linalg.norm(tips[60.0][:, :3] - tips[0.0][:, :3], axis=1)
    assert np.allclose(shift[:11], 0.0, atol=1e-9)  # nothing before the window
    assert shift[40] > 0.01  # a 60 N push moves the peg by centimetres


def test_peg_offset_moves_the_peg_off_the_end_effector_axis(make_env):
    env = make_env()
    u = env.unwrapped
    for offset_mm in (5.0, 0.0, 10.0):
        _, info = env.reset(seed=1, options={"peg_offset_mm": offset_mm})
        arm = u.arms[0]
        client = u.sim.client
        ee = client.getLinkState(arm.body, EE_LINK, computeForwardKinematics=1)
        peg = client.getLinkState(arm.body, TOOL_LINK, computeForwardKinematics=1)
        rot = np.array(client.getMatrixFromQuaternion(ee[5])).reshape(3, 3)
        local = rot.T @ (np.array(peg[4]) - np.array(ee[4]))
        assert np.isclose(np.linalg.norm(local[:2]) * 1000, offset_mm, atol=1e-3)  # float32 link poses
        assert abs(local[2]) < 1e-6
        assert np.isclose(np.linalg.norm(info["peg_offset_mm"]), offset_mm, atol=1e-9)


def test_real_safe_profile_runs_at_1khz_within_its_limits(make_env):
    env = make_env(action_space="joint_position")
    u = env.unwrapped
    assert [PROFILES["real_safe"].physics_steps(k) for k in range(6)] == [16, 17, 17, 16, 17, 17]
    assert [PROFILES["sim"].physics_steps(k) for k in range(3)] == [4, 4, 4]
    _, info = env.reset(seed=0, options={"controller_profile": "real_safe"})
    assert info["controller_profile"] == "real_safe"
    assert np.isclose(u.sim.client.getPhysicsEngineParameters()["fixedTimeStep"], 0.001)
    limits = CONTROLLER_LIMITS["real_safe"]
    rng = np.random.default_rng(0)
    for _ in range(40):
        env.step(np.sign(rng.uniform(-1, 1, size=14)))  # full-scale commands
        for arm, state in zip(u.arms, u._states):
            assert np.all(np.abs(arm.applied_torque) <= limits.torque_limits + 1e-9)
            assert np.all(np.abs(state.qd) <= limits.velocity_limits * 1.05)
    # Back to the simulator's profile on the next reset.
    _, info = env.reset(seed=0)
    assert info["controller_profile"] == "sim"
    assert np.isclose(u.sim.client.getPhysicsEngineParameters()["fixedTimeStep"], 1 / 240)


def test_fixed_cartesian_orientation_is_position_only_and_holds_the_approach_axes(make_env):
    env = make_env(action_space="cartesian_impedance", cartesian_orientation="fixed", initial_offset=0.05)
    assert env.action_space.shape == (6,)
    assert make_env(action_space="variable_impedance", cartesian_orientation="fixed").action_space.shape == (12,)
    env.reset(seed=2)
    for _ in range(90):
        env.step(np.zeros(6))
    peg, hole = env.unwrapped._states
    assert np.dot(peg.ee_rot[:, 2], [1.0, 0.0, 0.0]) > np.cos(np.radians(1))
    assert np.dot(hole.ee_rot[:, 2], [-1.0, 0.0, 0.0]) > np.cos(np.radians(1))
    with pytest.raises(ValueError, match="cartesian_orientation='fixed' needs action_space"):
        gym.make(envs.ENV_ID, action_space="joint_position", cartesian_orientation="fixed")


def _hold_constant_action(env, seed: int, action: np.ndarray, steps: int) -> np.ndarray:
    env.reset(seed=seed)
    for _ in range(steps):
        env.step(action)
    return np.stack([s.q for s in env.unwrapped._states])


def test_absolute_joint_targets_bring_any_start_to_the_same_configuration(make_env):
    """The paper's joint position action: q_desired itself. One constant action, two different starts (the
    +-10% spread): both arms end in the configuration the action names (home + band * a)."""
    env = make_env(action_space="joint_position", initial_offset=0.1)
    a_arm = np.array([0.2, -0.1, 0.15, 0.1, -0.2, 0.05, 0.3])
    action = np.concatenate([a_arm, -a_arm])
    ends = [_hold_constant_action(env, seed, action, 120) for seed in (1, 2)]
    u = env.unwrapped
    band = u.controllers[0].target_band_rad
    starts = []
    for seed in (1, 2):
        env.reset(seed=seed)
        starts.append(np.stack([s.q for s in u._states]))
    assert np.abs(starts[0] - starts[1]).max() > 0.05  # really two different starts
    for end in ends:
        for arm_index, (arm, a) in enumerate(zip(u.arms, (a_arm, -a_arm))):
            assert np.allclose(end[arm_index], arm.q_home + band * a, atol=0.01)
    assert np.abs(ends[0] - ends[1]).max() < 0.01


def test_delta_joint_targets_are_an_option_and_depend_on_the_start(make_env):
    env = make_env(action_space="joint_position", initial_offset=0.1, joint_target="delta")
    action = np.zeros(14)  # "no change": each arm stays where it starts
    ends = [_hold_constant_action(env, seed, action, 30) for seed in (1, 2)]
    assert np.abs(ends[0] - ends[1]).max() > 0.05


def test_info_reports_penetration_and_physical_success(make_env):
    env = make_env(action_space="cartesian_impedance", clearance_mm=0.5)
    obs, info = env.reset(seed=0)
    assert info["max_penetration_mm"] == 0.0 and info["max_penetration_inserted_mm"] == 0.0
    assert info["is_physical_success"] is False
    for _ in range(5):
        obs, _, _, _, info = env.step(np.zeros(12))
    assert info["max_penetration_mm"] >= info["penetration_mm"] >= 0.0
    assert info["is_physical_success"] == (info["is_success"] and info["max_penetration_inserted_mm"] < 0.25)


@pytest.mark.parametrize("action_space", ["joint_position", "cartesian_impedance"])
def test_a_reset_to_a_recorded_state_reproduces_it_and_what_follows(make_env, action_space):
    from envs.oracle import InsertionOracle

    env = make_env(action_space=action_space, terminate_on_success=False)
    env.reset(seed=3)
    oracle = InsertionOracle(env)
    oracle.reset()
    for _ in range(25):  # mid-motion: the arms have velocity
        env.step(oracle.act())
    state = env.unwrapped.joint_state()
    assert np.abs(state["qd"]).max() > 0.01
    actions = [oracle.act()]
    observations = [env.step(actions[0])[0]]
    for _ in range(4):
        actions.append(oracle.act())
        observations.append(env.step(actions[-1])[0])

    obs, _ = env.reset(seed=99, options={"start_state": state})  # another seed: the state decides, not the seed
    again = env.unwrapped.joint_state()
    np.testing.assert_allclose(again["q"], state["q"], atol=1e-9)
    np.testing.assert_allclose(again["qd"], state["qd"], atol=1e-9)
    replayed = [env.step(a)[0] for a in actions]
    for a, b in zip(observations, replayed):
        # q, q_dot and the goal follow the same path (the applied torques start at 0 instead of the old step's)
        for arm in range(2):
            block = slice(ARM_OBS_DIM * arm, ARM_OBS_DIM * arm + ARM_OBS_LAYOUT["q_dot"].stop)
            np.testing.assert_allclose(b["observation"][block], a["observation"][block], atol=2e-3)
        np.testing.assert_allclose(b["achieved_goal"], a["achieved_goal"], atol=5e-4)


@pytest.mark.parametrize(
    ("start_state", "message"),
    [
        ({"q": np.zeros((2, 7))}, "start_state must be a dict with keys ['q', 'qd']"),
        ({"q": np.zeros((2, 6)), "qd": np.zeros((2, 7))}, "start_state.q must be 2 x 7 finite numbers"),
        ({"q": np.full((2, 7), 9.0), "qd": np.zeros((2, 7))}, "start_state.q[0] must lie within the joint limits"),
        ({"q": np.zeros((2, 7)), "qd": np.full((2, 7), np.nan)}, "start_state.qd must be 2 x 7 finite numbers"),
    ],
)
def test_a_bad_start_state_is_an_error_that_names_it(make_env, start_state, message):
    env = make_env(action_space="joint_position")
    with pytest.raises(ValueError, match=re.escape(message)):
        env.reset(seed=0, options={"start_state": start_state})


@pytest.mark.parametrize("orientation", ["action", "fixed"])
def test_stiffness_action_indices_select_each_arms_stiffness(make_env, orientation):
    env = make_env(action_space="variable_impedance", cartesian_orientation=orientation).unwrapped
    env.reset(seed=0)
    pose_dim = env.controllers[0].pose_dim
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    action[env.stiffness_action_indices] = -1.0  # the softest gains, the pose leads untouched
    env.step(action)
    for ctrl in env.controllers:
        assert np.allclose(ctrl.kp[:3], ctrl.kp_pos_range[0])
        assert np.allclose(ctrl.kp[3:], ctrl.kp_ori_range[0] if pose_dim == 6 else ctrl.kp_ori)  # fixed: nominal
    assert len(env.stiffness_action_indices) == 2 * pose_dim
    assert len(make_env(action_space="cartesian_impedance").unwrapped.stiffness_action_indices) == 0


def test_the_observation_layout_names_each_arms_features(make_env):
    """``ARM_OBS_LAYOUT`` (what joint_residual's actor and the probes index by) says where each quantity lies."""
    from envs.robot import PANDA_TORQUE_LIMITS, PANDA_VELOCITY_LIMITS

    env = make_env(action_space="joint_position")
    env.reset(seed=3)
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
    u = env.unwrapped
    assert obs["observation"].shape == (2 * ARM_OBS_DIM,)
    covered = sorted(i for s in ARM_OBS_LAYOUT.values() for i in range(s.start, s.stop))
    assert covered == list(range(ARM_OBS_DIM))  # no gap, no overlap
    state = u.joint_state()
    for arm_index, arm in enumerate(u.arms):
        block = obs["observation"][ARM_OBS_DIM * arm_index: ARM_OBS_DIM * (arm_index + 1)]
        np.testing.assert_allclose(block[ARM_OBS_LAYOUT["q"]] * Q_SCALE, state["q"][arm_index], atol=1e-5)
        np.testing.assert_allclose(block[ARM_OBS_LAYOUT["q_dot"]] * PANDA_VELOCITY_LIMITS, state["qd"][arm_index], atol=1e-4)
        np.testing.assert_allclose(block[ARM_OBS_LAYOUT["torque"]] * PANDA_TORQUE_LIMITS, arm.applied_torque, atol=1e-3)
        np.testing.assert_allclose(block[ARM_OBS_LAYOUT["ee_pos"]], u._states[arm_index].ee_pos, atol=1e-6)
        assert np.linalg.norm(block[ARM_OBS_LAYOUT["ee_quat"]]) == pytest.approx(1.0, abs=1e-5)
    assert np.abs(state["qd"]).max() > 1e-3 and np.abs(u.arms[0].applied_torque).max() > 1e-3  # not a trivial state


def test_physical_reward_needs_the_contact_to_stay_under_half_the_clearance(make_env):
    """``physical_reward``: an inserted pose earns 1.0 only where the transition's deepest contact
    (``info["penetration_mm"]``) is under the physical bound (half the clearance: 0.25 mm at 0.5 mm), batched as
    HER relabels; without the option the same infos change nothing; missing infos are an error that says why."""
    plain, physical = make_env(clearance_mm=0.5), make_env(clearance_mm=0.5, physical_reward=True)
    obs, _ = physical.reset(seed=0)
    desired = np.tile(obs["desired_goal"], (4, 1))
    achieved = desired.copy()
    achieved[3] = obs["achieved_goal"]  # not inserted
    infos = np.array([{"penetration_mm": d} for d in (0.1, 0.25, 0.3, 0.0)], dtype=object)
    assert physical.unwrapped.compute_reward(achieved, desired, infos).tolist() == [1.0, 0.0, 0.0, 0.0]
    assert plain.unwrapped.compute_reward(achieved, desired, infos).tolist() == [1.0, 1.0, 1.0, 0.0]
    assert physical.unwrapped.compute_reward(desired[0], desired[0], {"penetration_mm": 0.2}) == 1.0
    penalised = make_env(clearance_mm=0.5, physical_reward=True, press_penalty=2.0)
    assert penalised.unwrapped.compute_reward(achieved, desired, infos).tolist() == [1.0, -2.0, -2.0, 0.0]
    assert penalised.unwrapped.compute_reward(desired[0], desired[0], {"penetration_mm": 0.3}) == -2.0
    for bad in (None, [{}] * 4, [{"penetration_mm": 0.0}] * 3):
        with pytest.raises(ValueError, match="physical_reward=True: compute_reward needs each transition's info"):
            physical.unwrapped.compute_reward(achieved, desired, bad)
    with pytest.raises(ValueError, match="physical_reward must be true or false"):
        make_env(physical_reward=1)
    with pytest.raises(ValueError, match=r"press_penalty=1 needs physical_reward=True"):
        make_env(press_penalty=1.0)
    with pytest.raises(ValueError, match=r"press_penalty must be a number >= 0 and <= 10"):
        make_env(physical_reward=True, press_penalty=11.0)


@pytest.mark.parametrize("press_penalty", [0.0, 3.0])
def test_physical_reward_is_zero_while_a_pushed_peg_sinks_into_the_wall(make_env, press_penalty):
    """Real contacts: the oracle inserts at 0.3 mm (bound 0.15 mm), then the peg arm's shoulder target is led 0.1
    rad past the oracle's, pressing the peg into the wall; the inserted steps with a contact at or past the bound
    earn 0.0 with ``physical_reward`` (-3.0 with ``press_penalty`` 3; each step's reward is ``compute_reward`` of
    its own goals and info), the gentle inserted steps 1.0."""
    from envs.oracle import InsertionOracle

    env = make_env(action_space="joint_position", clearance_mm=0.3, terminate_on_success=False, physical_reward=True,
                   press_penalty=press_penalty)
    env.reset(seed=1)
    oracle = InsertionOracle(env)
    oracle.reset()
    rewards, inserted_at = {"gentle": [], "deep": []}, None
    for step in range(400):
        action = oracle.act()
        if inserted_at is not None and step > inserted_at + 20:
            action[1] = min(1.0, action[1] + 0.1)  # the peg arm's joint 2 (shoulder): the push
        obs, reward, _, _, info = env.step(action)
        assert reward == env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        if info["is_success"]:
            inserted_at = step if inserted_at is None else inserted_at
            rewards["deep" if info["penetration_mm"] >= 0.15 else "gentle"].append(reward)
    assert len(rewards["gentle"]) > 20 and set(rewards["gentle"]) == {1.0}
    assert len(rewards["deep"]) > 20 and set(rewards["deep"]) == {-press_penalty}
