"""Single-arm controllers: control laws as pure functions, one small class per action space.

Each arm has its own controller and sees only its own state (decentralised); the only coupling of the
two arms is that one policy emits one action vector, sliced per arm by the env.

Timing: the policy sets a target once per policy step (``set_action``, 60 Hz); the controller tracks it
at the physics rate (``torque``, 240 Hz in ``sim``, 1 kHz in ``real_safe``) from the latest measured
state. Action components are in [-1, 1] and scaled as documented on each class.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from envs.config import JOINT_TARGETS
from envs.robot import PANDA_TORQUE_LIMITS, PANDA_VELOCITY_LIMITS, ArmDynamics, ArmState, JointState
from envs.rotations import orientation_error, rotvec_to_matrix

# ---------------------------------------------------------------------------------------------------
# Control laws (pure; arrays in, torques out)
# ---------------------------------------------------------------------------------------------------


_EYES = {n: np.eye(n) for n in (6, 7)}


def _eye(n: int) -> np.ndarray:
    """The identity (n, n), made once (read only)."""
    return _EYES[n] if n in _EYES else np.eye(n)


for _identity in _EYES.values():
    _identity.flags.writeable = False


def _gain(k: np.ndarray | float, v: np.ndarray) -> np.ndarray:
    """Apply a gain given as a scalar, a per-axis vector (n,) or a full matrix (n, n)."""
    k = np.asarray(k, dtype=np.float64)
    return k @ v if k.ndim == 2 else k * v


def critical_damping(kp: np.ndarray | float) -> np.ndarray:
    """Damping gain that makes ``x'' = kp e - kv x'`` critically damped: ``kv = 2 sqrt(kp)``."""
    return 2.0 * np.sqrt(np.asarray(kp, dtype=np.float64))


def joint_pd_torque(q, qd, q_des, kp, kv, tau_gravity) -> np.ndarray:
    """Joint position control (7,) N m: ``tau = kp (q_des - q) - kv q_dot + tau_g``.

    kp, kv: scalar, (7,) or (7, 7). ``tau_gravity`` is added as the Panda's torque interface does on
    the real robot (libfranka commands torques on top of its own gravity compensation); pass zeros for
    the bare law of the paper's equation.
    """
    return _gain(kp, q_des - q) - _gain(kv, qd) + tau_gravity


def mass_weighted_pd_torque(mass, q, qd, q_des, kp: float, kv: float, tau_gravity) -> np.ndarray:
    """``joint_pd_torque`` with the gains ``kp M(q)`` and ``kv M(q)`` (7,) N m, as one matrix product:
    ``tau = M (kp (q_des - q) - kv q_dot) + tau_g`` (joint position control's law)."""
    return mass @ (kp * (q_des - q) - kv * qd) + tau_gravity


def operational_space_inertia(jacobian: np.ndarray, mass: np.ndarray, damping: float = 1e-3,
                              minv_jt: np.ndarray | None = None) -> np.ndarray:
    """Task-space inertia ``Lambda = (J M^-1 J^T + damping I)^-1`` (6, 6); the damping keeps it finite
    near singularities. ``minv_jt``: ``M^-1 J^T`` where the caller has it (one solve per physics step)."""
    if minv_jt is None:
        minv_jt = np.linalg.solve(mass, jacobian.T)
    a = jacobian @ minv_jt
    return np.linalg.inv(a + damping * _eye(a.shape[0]))


def nullspace_torque(jacobian, mass, lam, q, qd, q_null, kp_null, kv_null, minv_jt: np.ndarray | None = None) -> np.ndarray:
    """Posture torque projected into the task null space (7,) N m.

    ``tau_ns = (I - J^T Jbar^T) M (kp_null (q_null - q) - kv_null q_dot)`` with the dynamically consistent
    inverse ``Jbar = M^-1 J^T Lambda``: it pulls the elbow toward ``q_null`` without disturbing the
    end-effector.
    """
    if minv_jt is None:
        minv_jt = np.linalg.solve(mass, jacobian.T)
    jbar = minv_jt @ lam
    projector = _eye(mass.shape[0]) - jacobian.T @ jbar.T
    return projector @ (mass @ (_gain(kp_null, q_null - q) - _gain(kv_null, qd)))


def cartesian_impedance_torque(jacobian, lam, dx, ee_vel, kp, kv, tau_gravity, tau_null) -> np.ndarray:
    """Cartesian impedance control (7,) N m.

    ``tau = J^T Lambda (kp dx - kv x_dot) + tau_gc + tau_ns`` (the paper's equation, with the damping
    sign written explicitly). dx (6,): position error m then rotation-vector error rad, world frame;
    ee_vel (6,) world frame; kp, kv scalar or (6,) (anisotropic).
    """
    # F = Lambda (kp dx - kv x_dot): a unit-mass spring-damper per task axis, scaled by the arm's inertia.
    wrench = lam @ (_gain(kp, dx) - _gain(kv, ee_vel))
    return jacobian.T @ wrench + tau_gravity + tau_null


def scale_unit_to_range(a: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Map a in [-1, 1] linearly onto [low, high]."""
    return low + (np.asarray(a) + 1.0) * 0.5 * (high - low)


# ---------------------------------------------------------------------------------------------------
# Controller profiles: the simulator's controller and a real Panda under safety settings
# ---------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ControllerLimits:
    """torque_limits (7,) N m; velocity_limits (7,) rad/s or None (no limit beyond the rated ones);
    stiffness_scale multiplies every stiffness (kp); damping follows it (kv = 2 sqrt(kp))."""

    torque_limits: np.ndarray
    velocity_limits: np.ndarray | None
    stiffness_scale: float


# The paper names torque, joint-velocity and stiffness limits for its real-robot runs but gives no
# values; these are ours: half the rated torques, 1 rad/s per joint, half the stiffness.
CONTROLLER_LIMITS = {
    "sim": ControllerLimits(PANDA_TORQUE_LIMITS, None, 1.0),
    "real_safe": ControllerLimits(0.5 * PANDA_TORQUE_LIMITS, np.full(7, 1.0), 0.5),
}
assert np.all(CONTROLLER_LIMITS["real_safe"].velocity_limits < PANDA_VELOCITY_LIMITS)


# ---------------------------------------------------------------------------------------------------
# One class per action space
# ---------------------------------------------------------------------------------------------------


class JointPositionController:
    """Action (7,): the desired joint positions, in one of two forms (the env's ``joint_target``):

    - ``absolute`` (the paper's "q_desired inferred by the policy", the default): the action *is* the
      target, ``q_target = q_home + band * a`` (rad; ``a = 0`` is the home pose, ``a = +-1`` is
      ``+-target_band_rad`` from it), clipped to the joint limits. The same action means the same
      configuration from any start.
    - ``delta`` (this project's first form, not the paper's): a change of the current position,
      ``q_target = q + dq_max * a``.

    Either way the target the PD law tracks during the policy step is ``q_des = q + clip(q_target - q,
    +-dq_max)``: the controller moves its set-point toward the target by at most ``dq_max`` per policy
    step (a motion generator's rate limit; a real Panda rejects set-point jumps), so an absolute target
    1 rad away is approached over 20 steps instead of being slammed into at full torque. In the delta
    form the limit never binds. ``q_des`` is fixed at the policy step and tracked at the physics rate.

    Gains: constant ``kp = w^2``, ``kv = 2 w`` (critically damped, bandwidth ``w``) in joint-acceleration
    units, weighted by the mass matrix: ``tau = M(q) (kp (q_des - q) - kv q_dot) + tau_g``. Measured with
    the oracle: per-joint scalar gains chatter at 240 Hz on the light wrist joints, and gains frozen at
    ``M(q_home)`` oscillate once the arm is far from home (4 of 12 insertions vs 12 of 12 with ``M(q)``).
    """

    action_dim = 7
    needs_mass = True
    needs_jacobian = False
    needs_ee_state = False  # torque() reads q and q_dot only: the physics loop reads no link state for it
    dq_max = 0.05  # rad per policy step: the delta form's scale and both forms' set-point rate limit
    # Half-width of the absolute targets' interval around q_home (rad), clipped to the joint limits. It holds
    # the +-10% start spread (at most 0.31 rad, joint 6) and the inserted configurations the oracle reaches
    # (12 of 12 within 1.0 rad but one joint at 1.5; 0.5 rad clipped the oracle to 4 of 6 insertions:
    # docs/ENVIRONMENT.md); a band around home rather than the joint range, so that a = 0 is the home pose
    # and one unit of action is ~3x finer.
    target_band_rad = 1.0
    omega = 25.0  # rad/s, closed-loop bandwidth of each joint

    def __init__(self, q_home, q_lower, q_upper, limits: ControllerLimits, joint_target: str = "absolute") -> None:
        if joint_target not in JOINT_TARGETS:
            raise ValueError(f"joint_target must be one of {list(JOINT_TARGETS)} (got {joint_target!r})")
        w = self.omega * np.sqrt(limits.stiffness_scale)
        self.kp = w**2
        self.kv = 2.0 * w
        self.q_home = np.asarray(q_home, dtype=np.float64)
        self.q_lower, self.q_upper = q_lower, q_upper
        self.limits = limits
        self.joint_target = joint_target
        self.q_target = None
        self.q_des = None

    def target_from_action(self, action: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The policy's target ``q_target`` (7,) rad for this action at joint positions ``q``."""
        if self.joint_target == "absolute":
            target = self.q_home + self.target_band_rad * np.asarray(action)
        else:
            target = q + self.dq_max * np.asarray(action)
        return np.clip(target, self.q_lower, self.q_upper)

    def action_for_target(self, q_target: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The action that asks for ``q_target`` (the inverse of ``target_from_action``, clipped to [-1, 1];
        for the delta form, shrunk along its direction so that it fits)."""
        if self.joint_target == "absolute":
            return np.clip((np.asarray(q_target) - self.q_home) / self.target_band_rad, -1.0, 1.0)
        a = (np.asarray(q_target) - q) / self.dq_max
        m = float(np.max(np.abs(a)))
        return a / m if m > 1.0 else a

    def set_action(self, action: np.ndarray, state: ArmState) -> dict:
        self.q_target = self.target_from_action(action, state.q)
        self.q_des = state.q + np.clip(self.q_target - state.q, -self.dq_max, self.dq_max)
        return {"q_des": self.q_des, "q_target": self.q_target}

    def torque(self, state: ArmState | JointState, dyn: ArmDynamics) -> np.ndarray:
        tau = mass_weighted_pd_torque(dyn.mass, state.q, state.qd, self.q_des, self.kp, self.kv, dyn.gravity)
        return np.clip(tau, -self.limits.torque_limits, self.limits.torque_limits)


class CartesianImpedanceController:
    """Action (6,): the pose error ``dx`` passed in directly (the paper's "instead of x_desired, dx"):
    position ``dp_max * a[:3]`` m and rotation vector ``drot_max * a[3:]`` rad, world frame. The target
    ``x + dx`` is fixed at the policy step and tracked at the physics rate.

    With ``fixed_rot`` (3, 3) the controller holds that world orientation itself and the action is the
    position part only (3,): the env's ``cartesian_orientation="fixed"``, an easier, non-paper setting.
    """

    action_dim = 6
    needs_mass = True
    needs_jacobian = True
    needs_ee_state = True
    dp_max = 0.01  # m per policy step (lead); larger leads push the peg into the walls at 0.5 mm
    drot_max = 0.05  # rad per policy step
    kp_pos = 600.0  # 1/s^2 (a unit-mass spring; Lambda turns it into N/m)
    kp_ori = 1500.0  # stiffer than position: keeps the peg from tilting and jamming under contact
    kp_null = 25.0
    kv_null = 10.0

    def __init__(self, q_null: np.ndarray, limits: ControllerLimits, fixed_rot: np.ndarray | None = None) -> None:
        self.q_null = q_null
        self.limits = limits
        self.fixed_rot = fixed_rot
        self.pose_dim = 3 if fixed_rot is not None else 6
        self.action_dim = self.pose_dim
        self.kp = limits.stiffness_scale * np.array([self.kp_pos] * 3 + [self.kp_ori] * 3)
        self.kv = critical_damping(self.kp)
        self.p_des = None
        self.rot_des = fixed_rot

    def _set_target(self, action: np.ndarray, state: ArmState) -> None:
        self.p_des = state.ee_pos + self.dp_max * action[:3]
        if self.fixed_rot is None:
            self.rot_des = rotvec_to_matrix(self.drot_max * action[3:6]) @ state.ee_rot

    def set_action(self, action: np.ndarray, state: ArmState) -> dict:
        self._set_target(action, state)
        return {"kp": self.kp}

    def torque(self, state: ArmState, dyn: ArmDynamics) -> np.ndarray:
        dx = np.concatenate([self.p_des - state.ee_pos, orientation_error(self.rot_des, state.ee_rot)])
        minv_jt = np.linalg.solve(dyn.mass, dyn.jacobian.T)  # M^-1 J^T, shared by Lambda and the null-space projector
        lam = operational_space_inertia(dyn.jacobian, dyn.mass, minv_jt=minv_jt)
        tau_ns = nullspace_torque(
            dyn.jacobian, dyn.mass, lam, state.q, state.qd, self.q_null, self.kp_null, self.kv_null, minv_jt=minv_jt
        )
        tau = cartesian_impedance_torque(dyn.jacobian, lam, dx, state.ee_vel, self.kp, self.kv, dyn.gravity, tau_ns)
        return np.clip(tau, -self.limits.torque_limits, self.limits.torque_limits)


class VariableImpedanceController(CartesianImpedanceController):
    """Action (12,): ``a[:6]`` as for Cartesian impedance; ``a[6:]`` anisotropic stiffness per axis,
    mapped linearly from [-1, 1] onto ``kp_pos_range`` (x, y, z) and ``kp_ori_range`` (rx, ry, rz);
    ``kv = 2 sqrt(kp)`` (critical damping). The ranges are centred on the fixed Cartesian gains, so
    ``a[6:] = 0`` is the Cartesian impedance controller. With ``fixed_rot``: (6,), position then the
    three translational stiffnesses (the rotational ones stay nominal)."""

    action_dim = 12
    kp_pos_range = (150.0, 1050.0)
    kp_ori_range = (500.0, 2500.0)

    def __init__(self, q_null: np.ndarray, limits: ControllerLimits, fixed_rot: np.ndarray | None = None) -> None:
        super().__init__(q_null, limits, fixed_rot)
        self.action_dim = 2 * self.pose_dim

    def set_action(self, action: np.ndarray, state: ArmState) -> dict:
        self._set_target(action, state)
        low = np.array([self.kp_pos_range[0]] * 3 + [self.kp_ori_range[0]] * 3)
        high = np.array([self.kp_pos_range[1]] * 3 + [self.kp_ori_range[1]] * 3)
        a_kp = np.zeros(6)  # the centre of each range: nominal
        a_kp[: self.pose_dim] = action[self.pose_dim : 2 * self.pose_dim]
        self.kp = self.limits.stiffness_scale * scale_unit_to_range(a_kp, low, high)
        self.kv = critical_damping(self.kp)
        return {"kp": self.kp}


CONTROLLERS = {
    "joint_position": JointPositionController,
    "cartesian_impedance": CartesianImpedanceController,
    "variable_impedance": VariableImpedanceController,
}


def make_controller(
    action_space: str, *, q_home, q_lower, q_upper, limits: ControllerLimits, fixed_rot=None, joint_target="absolute"
):
    """Name -> controller instance for one arm (``fixed_rot``: Cartesian spaces only; ``joint_target``:
    joint position only, see above)."""
    if action_space not in CONTROLLERS:
        raise ValueError(f"action_space must be one of {list(CONTROLLERS)} (got {action_space!r})")
    if action_space == "joint_position":
        if fixed_rot is not None:
            raise ValueError("a fixed orientation needs a Cartesian action space")
        return JointPositionController(q_home, q_lower, q_upper, limits, joint_target)
    return CONTROLLERS[action_space](q_home, limits, fixed_rot)


def arm_action_dim(action_space: str, fixed_orientation: bool) -> int:
    """Length of one arm's slice of the action vector."""
    dims = {"joint_position": 7, "cartesian_impedance": 6, "variable_impedance": 12}
    return dims[action_space] // 2 if fixed_orientation and action_space != "joint_position" else dims[action_space]
