"""One Franka Panda arm: loading, state, dynamics quantities and torque application.

The arm is torque controlled: its joint motors are disabled once at load, and one torque command
lasts one ``stepSimulation``. Frames: everything returned here is in the world frame. PyBullet's
``calculateJacobian`` answers in the base frame, so it is rotated by the base orientation here
(checked against finite differences in the tests).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from envs.assets import ARM_JOINTS, EE_LINK, TOOL_LINK
from envs.rotations import quat_to_matrix

# Panda rated joint torque limits (N m), from the Franka datasheet and the URDF's effort limits.
PANDA_TORQUE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
PANDA_VELOCITY_LIMITS = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
# The joint speed the solver never exceeds in the ``sim`` profile (pybullet's maxJointVelocity); high
# enough never to act in normal motion, it bounds q_dot in the observation if the arm is flung.
SOLVER_SPEED_CAP = 10.0 * PANDA_VELOCITY_LIMITS


@dataclasses.dataclass
class ArmState:
    """Measured state. q, qd: (7,) rad, rad/s. ee_pos (3,) m; ee_quat (4,) xyzw; ee_rot (3, 3);
    ee_vel (6,) linear m/s then angular rad/s, world frame."""

    q: np.ndarray
    qd: np.ndarray
    ee_pos: np.ndarray
    ee_quat: np.ndarray
    ee_rot: np.ndarray
    ee_vel: np.ndarray


@dataclasses.dataclass
class JointState:
    """The joints only: q, qd (7,) rad, rad/s (what joint position control reads at the physics rate)."""

    q: np.ndarray
    qd: np.ndarray


@dataclasses.dataclass
class ArmDynamics:
    """Model quantities at the current state. mass (7, 7); jacobian (6, 7) world frame, rows
    [linear; angular]; gravity (7,) N m: the torque that holds the arm still against gravity."""

    mass: np.ndarray | None
    jacobian: np.ndarray | None
    gravity: np.ndarray


class PandaArm:
    def __init__(self, client, urdf: Path, base_position, base_quat, q_home: np.ndarray) -> None:
        self.client = client
        self.base_position = np.asarray(base_position, dtype=np.float64)
        self.base_quat = np.asarray(base_quat, dtype=np.float64)
        self.base_rot = quat_to_matrix(self.base_quat)
        self.q_home = np.asarray(q_home, dtype=np.float64)
        self.joints = list(ARM_JOINTS)
        self.body = -1
        self.load(urdf)
        lim = [self.client.getJointInfo(self.body, j)[8:10] for j in self.joints]
        self.q_lower = np.array([low for low, _ in lim])
        self.q_upper = np.array([high for _, high in lim])
        self.applied_torque = np.zeros(7)

    def load(self, urdf: Path) -> None:
        """(Re)load the arm from ``urdf`` (e.g. with another peg offset); keeps its base pose."""
        if self.body >= 0:
            self.client.removeBody(self.body)
        self.urdf = urdf
        self.body = self.client.loadURDF(
            str(urdf), self.base_position, self.base_quat, useFixedBase=True,
            # Without this flag pybullet turns cylinders into convex-hull meshes: a polygonal peg jams.
            flags=self.client.URDF_USE_IMPLICIT_CYLINDER,
        )
        # Torque control needs the default velocity motors off (they would otherwise hold the joints).
        self.client.setJointMotorControlArray(
            self.body, self.joints, self.client.VELOCITY_CONTROL, forces=[0.0] * 7
        )

    def reset(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        qd = np.zeros(7) if qd is None else qd
        for j, qj, vj in zip(self.joints, q, qd):
            self.client.resetJointState(self.body, j, float(qj), float(vj))
        self.applied_torque = np.zeros(7)

    def read_state(self) -> ArmState:
        js = self.client.getJointStates(self.body, self.joints)
        q = np.array([s[0] for s in js])
        qd = np.array([s[1] for s in js])
        ls = self.client.getLinkState(self.body, EE_LINK, computeLinkVelocity=1, computeForwardKinematics=1)
        ee_quat = np.array(ls[5])
        return ArmState(
            q=q,
            qd=qd,
            ee_pos=np.array(ls[4]),
            ee_quat=ee_quat,
            ee_rot=quat_to_matrix(ee_quat),
            ee_vel=np.concatenate([ls[6], ls[7]]),
        )

    def read_joint_state(self) -> JointState:
        js = self.client.getJointStates(self.body, self.joints)
        return JointState(q=np.array([s[0] for s in js]), qd=np.array([s[1] for s in js]))

    def dynamics(self, q: np.ndarray, mass: bool = True, jacobian: bool = True) -> ArmDynamics:
        """Gravity torques always; the mass matrix and the Jacobian when asked (each costs a call)."""
        qs = q.tolist()
        zeros = [0.0] * 7
        gravity = np.array(self.client.calculateInverseDynamics(self.body, qs, zeros, zeros))
        m = np.array(self.client.calculateMassMatrix(self.body, qs)) if mass else None
        jac = None
        if jacobian:
            j_lin, j_ang = self.client.calculateJacobian(self.body, EE_LINK, [0.0, 0.0, 0.0], qs, zeros, zeros)
            jac = np.vstack([self.base_rot @ np.array(j_lin), self.base_rot @ np.array(j_ang)])
        return ArmDynamics(mass=m, jacobian=jac, gravity=gravity)

    def apply_torque(self, tau: np.ndarray) -> None:
        self.applied_torque = tau
        self.client.setJointMotorControlArray(self.body, self.joints, self.client.TORQUE_CONTROL, forces=tau.tolist())

    def tool_pose_quat(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose (position (3,), quaternion (4,) xyzw) of the tool link frame (peg or hole)."""
        ls = self.client.getLinkState(self.body, TOOL_LINK, computeForwardKinematics=1)
        return np.array(ls[4]), np.array(ls[5])

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose (position (3,), rotation (3, 3)) of the tool link frame (peg or hole)."""
        pos, quat = self.tool_pose_quat()
        return pos, quat_to_matrix(quat)

    def set_velocity_limits(self, limits: np.ndarray | None) -> None:
        """Joint speed limits enforced by the solver (``None``: ``SOLVER_SPEED_CAP``, i.e. in effect none)."""
        lim = SOLVER_SPEED_CAP if limits is None else limits
        for j, v in zip(self.joints, lim):
            self.client.changeDynamics(self.body, j, maxJointVelocity=float(v))
