import io
import json

import numpy as np
import pytest

from envs.oracle import InsertionOracle
from envs.recording import EpisodeRecording


@pytest.fixture
def recorded(make_env):
    env = make_env(action_space="joint_position", clearance_mm=2.0)
    env.reset(seed=1, options={"record": True, "disturbance_n": 5.0})
    oracle = InsertionOracle(env)
    oracle.reset()
    steps = 0
    while True:
        steps += 1
        _, _, terminated, truncated, info = env.step(oracle.act())
        if terminated or truncated:
            break
    return env, env.unwrapped.recording(), steps, info


def test_recording_holds_every_step(recorded):
    env, rec, steps, info = recorded
    assert rec.n_steps == steps
    assert rec.q.shape == (steps + 1, 2, 7) and rec.ee_pose.shape == (steps + 1, 2, 7)
    assert rec.peg_pose.shape == rec.hole_pose.shape == (steps + 1, 7)
    assert rec.action.shape == (steps, 14)
    assert rec.success[-1] and not rec.success[:-1].any()  # the episode ended at its first success
    assert rec.disturbance_active.tolist() == [10 <= t < 40 for t in range(steps)]
    assert np.allclose(rec.q[-1], np.stack([s.q for s in env.unwrapped._states]), atol=1e-6)
    assert rec.meta["config"]["action_space"] == "joint_position"
    assert np.isclose(np.linalg.norm(rec.meta["disturbance_force_n"]), 5.0)
    assert rec.meta["seed"] == 1 and rec.meta["arms"][0]["tool"] == "peg"
    # The policy's joint targets (absolute: home + band * action, per arm), before the rate limit.
    ctrl = env.unwrapped.controllers[0]
    for arm_index, arm in enumerate(env.unwrapped.arms):
        expected = np.clip(arm.q_home + ctrl.target_band_rad * rec.action[:, 7 * arm_index : 7 * (arm_index + 1)],
                           arm.q_lower, arm.q_upper)
        assert np.allclose(rec.q_target[:, arm_index], expected, atol=1e-5)


def test_bytes_round_trip_is_exact_and_compact(recorded):
    _, rec, steps, _ = recorded
    data = rec.to_bytes()
    back = EpisodeRecording.from_bytes(data)
    assert back.meta == rec.meta and back.version == 2
    for name in ("q", "ee_pose", "peg_pose", "hole_pose", "action", "reward", "success", "disturbance_active", "penetration_mm",
                 "q_target"):
        assert np.array_equal(getattr(back, name), getattr(rec, name)), name
    assert len(data) < 400 * steps  # float32, compressed: a few hundred bytes per step at most


def test_dict_form_is_json(recorded):
    _, rec, steps, _ = recorded
    d = json.loads(json.dumps(rec.to_dict()))
    assert d["format"] == "dualarm.episode" and d["version"] == 2
    assert len(d["q"]) == steps + 1 and d["success"][-1] is True
    assert len(d["q_target"]) == steps and len(d["q_target"][0]) == 2


def test_cartesian_recordings_have_no_joint_targets(make_env):
    env = make_env(action_space="cartesian_impedance")
    env.reset(seed=0, options={"record": True})
    env.step(env.action_space.sample())
    rec = env.unwrapped.recording()
    assert np.isnan(rec.q_target).all() and rec.to_dict()["q_target"] is None


def test_version_1_recordings_still_read(recorded):
    _, rec, steps, _ = recorded
    data = rec.to_bytes()
    with np.load(io.BytesIO(data)) as npz:  # rewrite as version 1: no q_target
        arrays = {k: npz[k] for k in npz.files if k not in ("header", "q_target")}
        header = json.loads(npz["header"].tobytes().decode())
    buf = io.BytesIO()
    np.savez(buf, header=np.frombuffer(json.dumps({**header, "version": 1}).encode(), dtype=np.uint8), **arrays)
    back = EpisodeRecording.from_bytes(buf.getvalue())
    assert back.version == 1 and back.q_target.shape == (steps, 2, 7) and np.isnan(back.q_target).all()
    assert np.array_equal(back.action, rec.action)


def test_unknown_versions_and_formats_are_refused(recorded):
    _, rec, _, _ = recorded
    rec_v3 = EpisodeRecording(**{**rec.__dict__, "version": 3})
    with pytest.raises(ValueError, match=r"version 3 not supported \(this reads \[1, 2\]\)"):
        EpisodeRecording.from_bytes(rec_v3.to_bytes())
    buf = io.BytesIO()
    np.savez(buf, header=np.frombuffer(json.dumps({"format": "other"}).encode(), dtype=np.uint8))
    with pytest.raises(ValueError, match="not a dualarm episode recording"):
        EpisodeRecording.from_bytes(buf.getvalue())


def test_a_recording_stops_when_the_next_episode_is_not_recorded(make_env):
    env = make_env()
    env.reset(seed=0, options={"record": True})
    env.step(env.action_space.sample())
    assert env.unwrapped.recording().n_steps == 1
    env.reset(seed=0)
    assert env.unwrapped.recording() is None


def test_goal_distance_from_the_recorded_poses_matches_the_env(recorded):
    env, rec, steps, info = recorded
    distances = rec.goal_distance_mm()
    assert distances.shape == (steps + 1,)
    # float32 poses in the recording: within 0.05 mm of the env's own figure at the last step
    assert distances[-1] == pytest.approx(info["goal_distance_mm"], abs=0.05)
    assert distances[-1] < 10.0 < distances[0]  # inserted at the end (delta 10 mm), far at the start
