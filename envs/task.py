"""The peg-in-hole task: goals, success, the sparse reward, disturbances and peg offsets.

Goal: the peg's pose relative to the hole, as two points on the peg axis expressed in the hole frame
(see ``assets.PegHoleGeometry``): the tip and a point ``axis_point_m`` behind it. ``desired_goal`` is the
inserted pose: tip at the hole's bottom centre, axis along the hole axis. Two points rather than the tip
alone, so that a peg whose tip reaches the goal while its body crosses the hole at an angle is not a
success.

Success and reward (the paper's equation): ``sum_i |achieved_i - desired_i| < delta``.
With ``delta = 10 mm`` over the six coordinates, and the tip's depth error counted twice (both points
move with it), success implies the tip is at most 5 mm from the bottom: the peg is inside the 40 mm deep
hole by at least 35 mm. A tilt of 10 degrees or more with the tip exactly at the goal already costs
more than delta.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from envs.assets import PegHoleGeometry

DISTURBANCE_STEPS = (10, 40)  # policy steps [start, end): 0.5 s at 60 Hz, from step 10 as in the paper


@dataclasses.dataclass(frozen=True)
class PegInHoleTask:
    geometry: PegHoleGeometry
    delta_m: float = 0.010
    axis_point_m: float = 0.06

    @property
    def desired_goal(self) -> np.ndarray:
        """(6,) m: tip at the hole frame's origin, the axis point ``axis_point_m`` up the hole axis."""
        return np.array([0.0, 0.0, 0.0, 0.0, 0.0, self.axis_point_m])

    def achieved_goal(self, peg_pos, peg_rot, hole_pos, hole_rot) -> np.ndarray:
        """(6,) m: peg tip and axis point in the hole frame, from the peg and hole link world poses."""
        g = self.geometry
        tip = peg_pos + peg_rot[:, 2] * g.peg_length_m
        back = tip - peg_rot[:, 2] * self.axis_point_m
        origin = hole_pos + hole_rot[:, 2] * g.bottom_thickness_m
        return np.concatenate([hole_rot.T @ (tip - origin), hole_rot.T @ (back - origin)])

    def goal_distance(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        """Sum of absolute differences over the last axis (m). Vectorised over leading batch axes."""
        return np.sum(np.abs(np.asarray(achieved) - np.asarray(desired)), axis=-1)

    def is_success(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        return self.goal_distance(achieved, desired) < self.delta_m

    @property
    def max_physical_penetration_m(self) -> float:
        """The deepest contact a physical insertion may have: half the clearance (0.25 mm at 0.5 mm). Deeper,
        the peg went into the wall instead of the hole (a solver artefact that a hard push causes)."""
        return 0.5 * self.geometry.clearance_mm / 1000.0

    def physical(self, max_penetration_inserted_m: float) -> bool:
        """Whether an insertion whose deepest contact while inserted was this deep (m) counts as physical."""
        return max_penetration_inserted_m < self.max_physical_penetration_m

    def compute_reward(self, achieved_goal, desired_goal, info=None) -> np.ndarray | float:
        """Sparse reward: 1.0 on success, else 0.0. Stateless and vectorised (HER relabels with it):
        inputs (6,) give a float, inputs (n, 6) give an array (n,). ``info`` is ignored."""
        return self.sparse_reward(self.is_success(achieved_goal, desired_goal))

    def sparse_reward(self, success, depth_m=None, press_penalty: float = 0.0) -> np.ndarray | float:
        """The reward of given successes: 1.0 where inserted, else 0.0; where the contact depths (m, shaped like
        ``success``) are given, ``-press_penalty`` (0.0 by default) where an inserted one reached the physical
        bound. A float for one, else float32."""
        reward = np.asarray(success, dtype=np.float32)
        if depth_m is not None:
            pressed = np.asarray(depth_m) >= self.max_physical_penetration_m
            reward = reward * (1.0 - pressed * (1.0 + press_penalty))
        return float(reward) if reward.ndim == 0 else reward.astype(np.float32)

    # --- evaluation knobs ------------------------------------------------------------------------

    @staticmethod
    def sample_disturbance(rng: np.random.Generator, magnitude_n: float) -> np.ndarray:
        """World-frame force (3,) N: ``magnitude_n`` in a direction uniform on the sphere."""
        if magnitude_n == 0.0:
            return np.zeros(3)
        direction = rng.normal(size=3)
        return magnitude_n * direction / np.linalg.norm(direction)

    @staticmethod
    def disturbance_active(step: int) -> bool:
        start, end = DISTURBANCE_STEPS
        return start <= step < end

    @staticmethod
    def sample_peg_offset(rng: np.random.Generator, offset_mm: float) -> tuple[float, float]:
        """Peg offset (m) in the end-effector's x-y plane (across the peg axis): exactly ``offset_mm``
        long, in a uniformly random direction. It models a peg grasped off-centre."""
        if offset_mm == 0.0:
            return (0.0, 0.0)
        angle = rng.uniform(0.0, 2.0 * np.pi)
        r = offset_mm / 1000.0
        return (round(r * np.cos(angle), 9), round(r * np.sin(angle), 9))
