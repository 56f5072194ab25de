"""A scripted (not learned) controller that inserts the peg: proof that the task is feasible.

It uses privileged state (the true peg and hole poses) and drives any of the three action spaces:
1. approach: the hole arm carries the hole to a meeting pose halfway between the two start poses, its
   axis horizontal and pointing at the peg arm; the peg arm puts the peg on the hole axis, tip
   ``standoff_m`` in front of the opening, following the hole wherever it is;
2. insert: once the peg is coaxial within a fraction of the clearance, the peg target slides down the
   axis ``insert_step_m`` per step toward the bottom.
Pose errors become actions through each action space's own scaling: Cartesian errors directly,
joint-space changes through damped least squares on the arm's Jacobian.
"""

from __future__ import annotations

import numpy as np

from envs.controllers import CartesianImpedanceController, JointPositionController, VariableImpedanceController
from envs.dual_arm_env import HOLE_ARM, PEG_ARM, DualArmPegInHoleEnv
from envs.rotations import orientation_error, rotation_aligning


MEETINGS = ("start", "home")
JOINT_LEADS = ("rate", "full")
INSERTIONS = ("latch", "smooth")


class InsertionOracle:
    standoff_m = 0.015
    insert_step_m = 0.01

    def __init__(self, env, insert: bool = True, side_push_steps: int = 0, meeting: str = "start",
                 joint_lead: str = "rate", insertion: str = "latch") -> None:
        """``insert=False`` stops after the approach: the peg is held coaxial in front of the hole.
        ``side_push_steps > 0``: a probe of contact penetration, not an insertion strategy. Once the peg is
        inserted, the peg arm pushes it sideways (horizontally, across the hole axis) as hard as its action
        space allows, for that many steps: the largest lead the controller accepts (Cartesian: ``dp_max``;
        joint position: every joint's set-point ``dq_max`` along the joint direction that moves the tip
        sideways fastest, centimetres at the end-effector), then goes on inserting."""
        if meeting not in MEETINGS:
            raise ValueError(f"meeting must be one of {', '.join(MEETINGS)} (got {meeting!r})")
        if insertion not in INSERTIONS:
            raise ValueError(f"insertion must be one of {', '.join(INSERTIONS)} (got {insertion!r})")
        if joint_lead not in JOINT_LEADS:
            raise ValueError(f"joint_lead must be one of {', '.join(JOINT_LEADS)} (got {joint_lead!r})")
        self.env: DualArmPegInHoleEnv = env.unwrapped
        self.meeting = meeting
        self.joint_lead = joint_lead
        self.insertion = insertion
        self.insert = insert
        self.side_push_steps = side_push_steps
        self.pushed_steps = 0
        self.push_lead_mm = 0.0  # the largest end-effector lead per step of the push (first-order, J dq)
        self.phase = "approach"
        self._meeting_pos: np.ndarray | None = None
        self._meeting_rot: np.ndarray | None = None

    def reset(self) -> None:
        """Call after ``env.reset()``: fixes the meeting pose for this episode."""
        env = self.env
        s_peg, s_hole = env._states
        _, hole_rot = env.arms[HOLE_ARM].tool_pose()
        peg_ee, hole_ee = s_peg.ee_pos, s_hole.ee_pos
        if self.meeting == "home":
            # The same meeting pose in every episode: the home poses', so that the target is a function of
            # what a policy observes (a start-dependent one is not, once the arms have moved).
            (peg_ee, _), (hole_ee, hole_ee_rot) = env.home_poses
            hole_rot = hole_ee_rot @ (s_hole.ee_rot.T @ hole_rot)  # the tool's constant rotation in the end-effector
        # Meet halfway between the end-effectors; the hole axis points from the hole arm to the peg arm.
        towards_peg = peg_ee - hole_ee
        towards_peg[2] = 0.0
        towards_peg /= np.linalg.norm(towards_peg)
        self._meeting_rot = rotation_aligning(hole_rot[:, 2], towards_peg) @ hole_rot
        self._meeting_pos = 0.5 * (peg_ee + hole_ee)
        self.phase = "approach"
        self.pushed_steps = 0
        self.push_lead_mm = 0.0

    def act(self) -> np.ndarray:
        env = self.env
        g = env.geometry
        peg_pos, peg_rot = env.arms[PEG_ARM].tool_pose()
        hole_pos, hole_rot = env.arms[HOLE_ARM].tool_pose()

        # Hole arm: hold the hole at the meeting pose.
        hole_target = (self._meeting_pos, self._meeting_rot)

        # Peg arm: peg tip on the hole axis, peg axis = -hole axis (pointing into the hole).
        axis = hole_rot[:, 2]
        bottom = hole_pos + axis * g.bottom_thickness_m
        tip = peg_pos + peg_rot[:, 2] * g.peg_length_m
        depth_coord = float(np.dot(tip - bottom, axis))  # tip height above the bottom along the axis
        lateral = (tip - bottom) - depth_coord * axis
        tilt = np.arccos(np.clip(-np.dot(peg_rot[:, 2], axis), -1.0, 1.0))
        clearance_m = g.clearance_mm / 1000.0
        mouth = g.hole_depth_m + self.standoff_m
        if self.insertion == "smooth" and self.insert:
            # No latch: how far down to go is a continuous function of the pose now (inside the hole: down;
            # above it: down as far as the peg is coaxial, full at 0.2 x the clearance, none past 0.4 x).
            if depth_coord <= g.hole_depth_m:
                align = 1.0
            else:
                lat = np.clip((0.4 * clearance_m - np.linalg.norm(lateral)) / (0.2 * clearance_m), 0.0, 1.0)
                tilt_ok = np.clip((0.4 * clearance_m / g.hole_depth_m - tilt) / (0.2 * clearance_m / g.hole_depth_m), 0.0, 1.0)
                align = float(lat * tilt_ok)
            s_target = (1.0 - align) * mouth + align * max(0.0, depth_coord - self.insert_step_m)
            self.phase = "insert" if align > 0.5 else "approach"
        else:
            if self.insert and self.phase == "approach" and depth_coord > g.hole_depth_m:
                if np.linalg.norm(lateral) < 0.2 * clearance_m and tilt < 0.2 * clearance_m / g.hole_depth_m:
                    self.phase = "insert"
            s_target = max(0.0, depth_coord - self.insert_step_m) if self.phase == "insert" else mouth
        peg_rot_target = rotation_aligning(peg_rot[:, 2], -axis) @ peg_rot
        tip_target = bottom + axis * s_target
        peg_origin_target = tip_target - peg_rot_target[:, 2] * g.peg_length_m

        # Tool targets -> end-effector targets through the (constant) tool-in-end-effector transforms.
        targets = [(peg_origin_target, peg_rot_target), hole_target]
        tools = [(peg_pos, peg_rot), (hole_pos, hole_rot)]
        actions = []
        for arm_index, (target, tool, state, ctrl) in enumerate(zip(targets, tools, env._states, env.controllers)):
            ee_rot = state.ee_rot
            tool_in_ee_rot = ee_rot.T @ tool[1]
            tool_in_ee_pos = ee_rot.T @ (tool[0] - state.ee_pos)
            ee_rot_target = target[1] @ tool_in_ee_rot.T
            ee_pos_target = target[0] - ee_rot_target @ tool_in_ee_pos
            dx = np.concatenate([ee_pos_target - state.ee_pos, orientation_error(ee_rot_target, ee_rot)])
            actions.append(self._to_action(ctrl, env.arms[arm_index], state, dx, compliant=self.phase == "insert",
                                           full_lead=self.joint_lead == "full"))
        if self.pushed_steps < self.side_push_steps and env.task.is_success(env._achieved_goal(), env.task.desired_goal):
            actions[PEG_ARM] = self._side_push(env.controllers[PEG_ARM], env.arms[PEG_ARM], env._states[PEG_ARM], axis, actions[PEG_ARM])
            self.pushed_steps += 1
        return np.concatenate(actions).astype(np.float32)

    def _side_push(self, ctrl, arm, state, hole_axis: np.ndarray, action: np.ndarray) -> np.ndarray:
        side = np.cross(hole_axis, [0.0, 0.0, 1.0])
        side /= np.linalg.norm(side)
        if isinstance(ctrl, JointPositionController):
            jac = arm.dynamics(state.q).jacobian[:3]
            dq = jac.T @ side
            dq = ctrl.dq_max * dq / np.max(np.abs(dq))  # the rate limit saturated on the fastest joint
            self.push_lead_mm = max(self.push_lead_mm, 1000.0 * float(np.linalg.norm(jac @ dq)))
            # Ask for a target well past the set-point limit, so that the controller moves at its full rate.
            return ctrl.action_for_target(state.q + 4.0 * dq, state.q)
        push = action.copy()
        push[:3] = side  # full-scale lead sideways: dp_max
        self.push_lead_mm = max(self.push_lead_mm, 1000.0 * ctrl.dp_max)
        return push

    @staticmethod
    def _to_action(ctrl, arm, state, dx: np.ndarray, compliant: bool, full_lead: bool = False) -> np.ndarray:
        if isinstance(ctrl, JointPositionController):
            jac = arm.dynamics(state.q).jacobian
            # Damped least squares, dq = J^+ dx with J^+ = J^T (J J^T + lambda^2 I)^-1, plus a pull toward
            # the home posture in the null space, so the redundant elbow does not drift to a joint limit.
            pinv = jac.T @ np.linalg.inv(jac @ jac.T + 1e-4 * np.eye(6))
            dq = pinv @ dx + (np.eye(7) - pinv @ jac) @ (0.1 * (arm.q_home - state.q))
            if full_lead and ctrl.joint_target == "absolute":
                # The whole linearised step as the target: near the goal it is the goal configuration itself
                # (a nearly constant action); the controller's set-point rate limit paces the motion.
                return ctrl.action_for_target(state.q + dq, state.q)
            return ctrl.action_for_target(state.q + _scale_into_unit(dq / ctrl.dq_max) * ctrl.dq_max, state.q)
        assert isinstance(ctrl, CartesianImpedanceController)
        a = _scale_into_unit(dx[:3] / ctrl.dp_max)
        if ctrl.pose_dim == 6:  # the rotation too (with a fixed orientation the controller holds it)
            a = np.concatenate([a, _scale_into_unit(dx[3:] / ctrl.drot_max)])
        if isinstance(ctrl, VariableImpedanceController):
            # Nominal stiffness while approaching; softer in translation while inserting, so the peg
            # complies with the walls instead of pressing into them.
            stiffness = np.array([-0.5] * 3 + [0.0] * 3)[: ctrl.pose_dim] if compliant else np.zeros(ctrl.pose_dim)
            a = np.concatenate([a, stiffness])
        return a


def _scale_into_unit(v: np.ndarray) -> np.ndarray:
    """Shrink v uniformly (keeping its direction) so that every component is within [-1, 1]."""
    m = float(np.max(np.abs(v)))
    return v / m if m > 1.0 else v
