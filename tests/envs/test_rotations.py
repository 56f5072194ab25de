import numpy as np
import pytest

from envs.rotations import (
    canonical_quat,
    matrix_to_quat,
    matrix_to_rotvec,
    orientation_error,
    quat_to_matrix,
    rotvec_to_matrix,
)


def _random_rotations(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.normal(size=4)
        yield quat_to_matrix(q / np.linalg.norm(q))


def test_quat_matrix_round_trip():
    for rot in _random_rotations(50):
        assert np.allclose(quat_to_matrix(matrix_to_quat(rot)), rot, atol=1e-12)
        assert np.allclose(rot @ rot.T, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]])
def test_180_degree_rotations_convert_exactly(axis):
    # trace = -1: a naive (trace-based) conversion divides by ~0 here.
    axis = np.array(axis, dtype=float) / np.linalg.norm(axis)
    rot = rotvec_to_matrix(np.pi * axis)
    q = matrix_to_quat(rot)
    assert np.allclose(quat_to_matrix(q), rot, atol=1e-12)
    assert abs(abs(q[3])) < 1e-12


def test_rotvec_round_trip_and_orientation_error():
    rng = np.random.default_rng(1)
    for _ in range(50):
        v = rng.normal(size=3)
        v *= rng.uniform(0.0, 3.0) / np.linalg.norm(v)
        assert np.allclose(matrix_to_rotvec(rotvec_to_matrix(v)), v, atol=1e-9)
    for r_cur in _random_rotations(20, seed=2):
        delta = np.array([0.1, -0.2, 0.05])
        r_des = rotvec_to_matrix(delta) @ r_cur
        assert np.allclose(orientation_error(r_des, r_cur), delta, atol=1e-9)


def test_canonical_quat_has_non_negative_w():
    q = canonical_quat(np.array([0.1, 0.2, 0.3, -0.9]))
    assert q[3] > 0
    assert np.isclose(np.linalg.norm(q), 1.0)
