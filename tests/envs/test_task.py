"""Success means a real insertion: the goal, delta and the poses that must not count."""

import numpy as np
import pytest

from envs.assets import PegHoleGeometry
from envs.rotations import rotvec_to_matrix
from envs.task import PegInHoleTask

GEOMETRY = PegHoleGeometry(clearance_mm=0.5)
TASK = PegInHoleTask(GEOMETRY)
# The hole link placed so that the hole frame (inner bottom centre, z out of the opening) is the world frame.
HOLE_POS = np.array([0.0, 0.0, -GEOMETRY.bottom_thickness_m])
HOLE_ROT = np.eye(3)


def goal_for(tip, pointing):
    """Achieved goal of a peg whose tip is at ``tip`` (hole frame) and whose axis points along ``pointing``
    (from the peg's base toward its tip)."""
    u = np.asarray(pointing, dtype=float) / np.linalg.norm(pointing)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, u)
    angle = np.arctan2(np.linalg.norm(axis), np.dot(z, u))
    rot = rotvec_to_matrix(axis / np.linalg.norm(axis) * angle) if np.linalg.norm(axis) > 1e-12 else (
        np.eye(3) if u[2] > 0 else np.diag([1.0, -1.0, -1.0])
    )
    peg_pos = np.asarray(tip, dtype=float) - rot[:, 2] * GEOMETRY.peg_length_m
    return TASK.achieved_goal(peg_pos, rot, HOLE_POS, HOLE_ROT)


DOWN = [0.0, 0.0, -1.0]  # into the hole


def success(goal):
    return bool(TASK.is_success(goal, TASK.desired_goal))


def test_fully_inserted_peg_is_a_success_and_reaches_the_desired_goal():
    goal = goal_for([0.0, 0.0, 0.0], DOWN)
    assert np.allclose(goal, TASK.desired_goal, atol=1e-12)
    assert success(goal)
    assert success(goal_for([0.0002, -0.0002, 0.004], DOWN))  # 36 mm deep, against a wall


@pytest.mark.parametrize(
    ("case", "tip", "pointing"),
    [
        ("beside the hole, outside its wall, tip at the bottom's height", [0.04, 0.0, 0.0], DOWN),
        ("beside the hole, tip level with the opening", [0.0, 0.03, 0.04], DOWN),
        ("in front of the opening, coaxial", [0.0, 0.0, 0.045], DOWN),
        ("just inside the opening (1 mm)", [0.0, 0.0, 0.039], DOWN),
        ("inserted 34 mm only", [0.0, 0.0, 0.006], DOWN),
        ("tip at the goal, axis crossing at 10 degrees", [0.0, 0.0, 0.0], [np.sin(np.radians(10)), 0.0, -np.cos(np.radians(10))]),
        ("tip at the goal, axis crossing at 30 degrees", [0.0, 0.0, 0.0], [0.0, np.sin(np.radians(30)), -np.cos(np.radians(30))]),
        ("across the hole, perpendicular", [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]),
        ("pointing out of the hole", [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
    ],
)
def test_poses_that_are_not_an_insertion_are_not_a_success(case, tip, pointing):
    goal = goal_for(tip, pointing)
    assert not success(goal), case
    assert TASK.compute_reward(goal, TASK.desired_goal, {}) == 0.0


def test_every_success_is_at_least_35_mm_deep_and_on_the_axis():
    rng = np.random.default_rng(0)
    desired = TASK.desired_goal
    goals = desired + rng.uniform(-0.006, 0.006, size=(200_000, 6))
    ok = TASK.is_success(goals, desired)
    assert 100 < ok.sum() < len(goals)
    # The two depth errors add up to less than delta: on average each point is < 5 mm from its inserted
    # depth; and no lateral coordinate of either point is 10 mm or more off the axis.
    depth_error = (np.abs(goals[ok, 2] - desired[2]) + np.abs(goals[ok, 5] - desired[5])) / 2
    assert np.all(depth_error < 0.005)
    assert np.all(np.abs(goals[ok][:, [0, 1, 3, 4]]) < 0.010)


def test_reward_batch_shapes():
    desired = np.tile(TASK.desired_goal, (4, 3, 1))
    assert TASK.compute_reward(desired, desired, None).shape == (4, 3)
    assert isinstance(TASK.compute_reward(TASK.desired_goal, TASK.desired_goal, None), float)


def test_disturbance_and_peg_offset_sampling():
    rng = np.random.default_rng(0)
    forces = np.array([TASK.sample_disturbance(rng, 30.0) for _ in range(2000)])
    assert np.allclose(np.linalg.norm(forces, axis=1), 30.0)
    assert np.all(np.abs(forces.mean(axis=0)) < 1.5)  # isotropic
    assert np.array_equal(TASK.sample_disturbance(rng, 0.0), np.zeros(3))
    offsets = np.array([TASK.sample_peg_offset(rng, 7.0) for _ in range(500)])
    assert np.allclose(np.linalg.norm(offsets, axis=1), 0.007, atol=1e-8)
    assert TASK.sample_peg_offset(rng, 0.0) == (0.0, 0.0)
