"""Control laws against closed-form cases."""

import numpy as np
import pytest

from envs import controllers as ctl
from envs.robot import ArmDynamics, ArmState

RNG = np.random.default_rng(0)


def _spd(n, seed):
    a = np.random.default_rng(seed).normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


def test_joint_pd_zero_error_gives_gravity_compensation_only():
    q = RNG.normal(size=7)
    g = RNG.normal(size=7)
    tau = ctl.joint_pd_torque(q, np.zeros(7), q, kp=100.0, kv=20.0, tau_gravity=g)
    assert np.allclose(tau, g)


def test_joint_pd_matches_the_formula_with_scalar_vector_and_matrix_gains():
    q, qd, q_des = RNG.normal(size=(3, 7))
    kp_vec = np.arange(1.0, 8.0)
    kv_vec = np.arange(7.0, 0.0, -1.0)
    expected = kp_vec * (q_des - q) - kv_vec * qd
    assert np.allclose(ctl.joint_pd_torque(q, qd, q_des, kp_vec, kv_vec, np.zeros(7)), expected)
    assert np.allclose(ctl.joint_pd_torque(q, qd, q_des, np.diag(kp_vec), np.diag(kv_vec), np.zeros(7)), expected)
    assert np.allclose(ctl.joint_pd_torque(q, qd, q_des, 3.0, 2.0, np.zeros(7)), 3.0 * (q_des - q) - 2.0 * qd)


@pytest.mark.parametrize("kp", [0.0, 1.0, 600.0, np.array([100.0, 400.0, 900.0])])
def test_critical_damping(kp):
    kv = ctl.critical_damping(kp)
    assert np.allclose(kv, 2.0 * np.sqrt(kp))
    # x'' + kv x' + kp x = 0 has a double root at -sqrt(kp): discriminant zero.
    assert np.allclose(kv**2 - 4.0 * np.asarray(kp), 0.0)


def test_operational_space_inertia_with_a_known_jacobian():
    # J = [I6 | 0] on a diagonal mass matrix: Lambda is the top-left 6x6 of M (up to the damping).
    mass = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0])
    jac = np.hstack([np.eye(6), np.zeros((6, 1))])
    lam = ctl.operational_space_inertia(jac, mass, damping=0.0)
    assert np.allclose(lam, np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]))


def test_cartesian_impedance_zero_error_gives_gravity_compensation_only():
    mass = _spd(7, 1)
    jac = np.random.default_rng(2).normal(size=(6, 7))
    lam = ctl.operational_space_inertia(jac, mass)
    q = RNG.normal(size=7)
    g = RNG.normal(size=7)
    # At the null-space target and at rest, the posture term vanishes too.
    tau_ns = ctl.nullspace_torque(jac, mass, lam, q, np.zeros(7), q, 25.0, 10.0)
    assert np.allclose(tau_ns, 0.0)
    tau = ctl.cartesian_impedance_torque(jac, lam, np.zeros(6), np.zeros(6), 600.0, 49.0, g, tau_ns)
    assert np.allclose(tau, g)


def test_cartesian_impedance_with_a_known_jacobian():
    # J = [I6 | 0], M = I: tau[:6] = kp dx - kv v (+ g), the 7th joint gets only g.
    jac = np.hstack([np.eye(6), np.zeros((6, 1))])
    mass = np.eye(7)
    lam = ctl.operational_space_inertia(jac, mass, damping=0.0)
    dx = np.array([0.01, -0.02, 0.03, 0.1, 0.0, -0.1])
    vel = np.array([0.1, 0.0, 0.0, 0.0, 0.2, 0.0])
    kp = np.array([600.0, 600.0, 600.0, 1500.0, 1500.0, 1500.0])
    kv = ctl.critical_damping(kp)
    g = np.arange(7.0)
    tau = ctl.cartesian_impedance_torque(jac, lam, dx, vel, kp, kv, g, np.zeros(7))
    assert np.allclose(tau[:6], kp * dx - kv * vel + g[:6])
    assert np.isclose(tau[6], g[6])


def test_nullspace_torque_does_not_move_the_end_effector():
    # Dynamically consistent: the task-space force of tau_ns is zero, Jbar^T tau_ns = 0.
    mass = _spd(7, 3)
    jac = np.random.default_rng(4).normal(size=(6, 7))
    lam = ctl.operational_space_inertia(jac, mass, damping=0.0)
    q, qd, q_null = RNG.normal(size=(3, 7))
    tau_ns = ctl.nullspace_torque(jac, mass, lam, q, qd, q_null, 25.0, 10.0)
    jbar = np.linalg.solve(mass, jac.T) @ lam
    assert np.linalg.norm(tau_ns) > 1e-3
    assert np.allclose(jbar.T @ tau_ns, 0.0, atol=1e-9)


def _state(q=None):
    q = np.zeros(7) if q is None else q
    return ArmState(q=q, qd=np.zeros(7), ee_pos=np.zeros(3), ee_quat=np.array([0, 0, 0, 1.0]), ee_rot=np.eye(3), ee_vel=np.zeros(6))


def test_variable_impedance_maps_the_stiffness_action_and_damps_critically():
    limits = ctl.CONTROLLER_LIMITS["sim"]
    c = ctl.VariableImpedanceController(np.zeros(7), limits)
    c.set_action(np.concatenate([np.zeros(6), -np.ones(3), np.ones(3)]), _state())
    assert np.allclose(c.kp[:3], c.kp_pos_range[0])
    assert np.allclose(c.kp[3:], c.kp_ori_range[1])
    assert np.allclose(c.kv, 2.0 * np.sqrt(c.kp))
    c.set_action(np.zeros(12), _state())
    # The centre of the range is the fixed Cartesian impedance controller.
    fixed = ctl.CartesianImpedanceController(np.zeros(7), limits)
    assert np.allclose(c.kp, fixed.kp)


def test_real_safe_profile_scales_stiffness_and_clips_torque():
    safe = ctl.CONTROLLER_LIMITS["real_safe"]
    c = ctl.CartesianImpedanceController(np.zeros(7), safe)
    assert np.allclose(c.kp, 0.5 * ctl.CartesianImpedanceController(np.zeros(7), ctl.CONTROLLER_LIMITS["sim"]).kp)
    j = ctl.JointPositionController(np.zeros(7), -np.ones(7) * 3, np.ones(7) * 3, safe)
    j.set_action(np.ones(7), _state())
    dyn = ArmDynamics(mass=np.eye(7) * 50.0, jacobian=None, gravity=np.zeros(7))
    tau = j.torque(_state(), dyn)
    assert np.all(np.abs(tau) <= safe.torque_limits + 1e-12)
    assert np.any(np.isclose(np.abs(tau), safe.torque_limits))


def test_joint_position_delta_action_is_a_clipped_change():
    c = ctl.JointPositionController(np.zeros(7), np.full(7, -0.1), np.full(7, 0.1), ctl.CONTROLLER_LIMITS["sim"], "delta")
    out = c.set_action(np.array([1, -1, -0.5, 0, 0, 0, 0.0]), _state(np.full(7, 0.08)))
    assert np.allclose(out["q_des"], [0.1, 0.08 - c.dq_max, 0.08 - 0.5 * c.dq_max, 0.08, 0.08, 0.08, 0.08])


def test_joint_position_absolute_action_is_the_target_around_home_reached_at_a_bounded_rate():
    home = np.linspace(-0.5, 0.5, 7)
    c = ctl.JointPositionController(home, np.full(7, -1.2), np.full(7, 1.2), ctl.CONTROLLER_LIMITS["sim"])
    assert c.joint_target == "absolute"
    a = np.array([0.0, 0.5, -0.5, 1.0, -1.0, 0.02, -0.03])
    q = home + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    out = c.set_action(a, _state(q))
    # The target: home + band * a, clipped to the limits (joints 4 and 5 hit +-1.2).
    expected = np.clip(home + c.target_band_rad * a, -1.2, 1.2)
    assert np.allclose(out["q_target"], expected)
    # The set-point moves toward it by at most dq_max; targets closer than that are taken exactly.
    step = out["q_des"] - q
    assert np.all(np.abs(step) <= c.dq_max + 1e-12)
    near = np.abs(expected - q) <= c.dq_max
    assert near[0] and near[5] and near[6] and not near[3]
    assert np.allclose(out["q_des"][near], expected[near])
    assert np.allclose(step[~near], c.dq_max * np.sign(expected - q)[~near])
    # The same action from another position asks for the same target.
    assert np.allclose(c.set_action(a, _state(q + 0.3))["q_target"], expected)
    # action_for_target inverts it inside the band.
    assert np.allclose(c.action_for_target(home + 0.25, q), 0.25 / c.target_band_rad)


def test_joint_target_is_validated():
    with pytest.raises(ValueError, match=r"joint_target must be one of \['absolute', 'delta'\] \(got 'relative'\)"):
        ctl.JointPositionController(np.zeros(7), -np.ones(7), np.ones(7), ctl.CONTROLLER_LIMITS["sim"], "relative")


def test_unknown_controller_name_is_rejected():
    with pytest.raises(ValueError, match="action_space must be one of"):
        ctl.make_controller("torque", q_home=np.zeros(7), q_lower=None, q_upper=None, limits=ctl.CONTROLLER_LIMITS["sim"])
