"""``DualArmPegInHole-v0``: two Panda arms, a peg on one, a hole on the other, one policy for both.

The env composes the simulation facade, two ``PandaArm``s with one controller each, and the task.
It knows nothing of SB3, databases or HTTP. Conventions, units and the reasons behind every number are
in docs/ENVIRONMENT.md.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.assets import TOOL_LINK, PegHoleGeometry, hole_urdf, peg_urdf
from envs.config import ENV_ID, EnvConfig
from envs.controllers import CONTROLLER_LIMITS, arm_action_dim, make_controller
from envs.recording import EpisodeRecorder, EpisodeRecording
from envs.robot import PANDA_TORQUE_LIMITS, PANDA_VELOCITY_LIMITS, SOLVER_SPEED_CAP, PandaArm
from envs.rotations import canonical_quat, rotation_aligning
from envs.sim import POLICY_HZ, PhysicsProfile, Simulation
from envs.task import PegInHoleTask

# The paper's initial joint positions (rad).
Q_INIT = np.array([0.0, -0.54, 0.0, -2.0, -0.3, 3.14, 1.0])
# With both bases facing +y, Q_INIT points both end-effectors along +y, parallel and 1.3 m apart.
# The smallest change that points them at each other: joint 1 turned by -pi/2 on the left (peg) arm and
# +pi/2 on the right (hole) arm; then they start ~0.34 m apart, nearly coaxial (6 degrees up each).
Q_HOME = (
    np.concatenate([[-np.pi / 2], Q_INIT[1:]]),
    np.concatenate([[np.pi / 2], Q_INIT[1:]]),
)
BASE_SEPARATION_M = 1.3
BASE_YAW = np.pi / 2  # both bases face +y ("oriented to the same side")

PROFILES = {
    # 240 Hz control and physics as in the paper; Bullet splits each step in 4 for contacts.
    "sim": PhysicsProfile(physics_hz=240.0, solver_substeps=4),
    # the real robot's 1 kHz loop: fine enough for contacts without solver substeps.
    "real_safe": PhysicsProfile(physics_hz=1000.0, solver_substeps=1),
}

Q_SCALE = np.pi  # observation: q / pi, q_dot / rated speed, tau / rated torque (see _observation)
GOAL_BOUND_M = 5.0  # the peg tip is never farther than ~2.8 m from the hole (two arms' reach + 1.3 m)

PEG_ARM, HOLE_ARM = 0, 1
ARM_NAMES = ("peg_arm", "hole_arm")
# Each arm's block of the observation, in order (peg arm first, then hole arm, ARM_OBS_DIM apart), in the
# scaled units of ``_observation``: the one statement of the layout that the policy's structure
# (``joint_residual``) and the probes (scripts/bc_ceiling.py ``--hide``) read.
ARM_OBS_LAYOUT = {
    "q": slice(0, 7),          # joint positions / Q_SCALE
    "q_dot": slice(7, 14),     # joint velocities / the rated speeds
    "torque": slice(14, 21),   # applied torques / the rated torques
    "ee_pos": slice(21, 24),   # end-effector position, m (world frame)
    "ee_quat": slice(24, 28),  # end-effector orientation, canonical unit quaternion (x, y, z, w)
}
ARM_OBS_DIM = max(s.stop for s in ARM_OBS_LAYOUT.values())


def _penetrations_m(info, shape: tuple) -> np.ndarray:
    """``info["penetration_mm"]`` (m) of one info dict, or of each of a sequence of them shaped like the rewards."""
    infos = [info] if isinstance(info, dict) else (None if info is None else list(np.ravel(np.asarray(info, dtype=object))))
    if infos is None or len(infos) != max(1, int(np.prod(shape))) or not all(isinstance(i, dict) and "penetration_mm" in i
                                                                               for i in infos):
        raise ValueError("physical_reward=True: compute_reward needs each transition's info with 'penetration_mm' "
                         f"(one per goal, {int(np.prod(shape)) or 1} here; got {type(info).__name__}); "
                         "a HER buffer must keep the infos (worker.training.replay_buffer.ContactHerReplayBuffer)")
    return np.asarray([float(i["penetration_mm"]) for i in infos]).reshape(shape) / 1000.0


class DualArmPegInHoleEnv(gym.Env):
    """Observation (Dict): ``observation`` (56,) = for the peg arm then the hole arm
    ``[q / pi (7), q_dot / rated speed (7), tau / rated torque (7) (applied), ee_pos (3) m, ee_quat (4) xyzw,
    w >= 0]``;
    ``achieved_goal`` / ``desired_goal`` (6,) m (see ``envs.task``).
    Action: ``[peg arm action, hole arm action]`` in [-1, 1] (values outside are clipped), each sized by
    its controller: 7 (joint_position), 6 (cartesian_impedance), 12 (variable_impedance).
    Reward: 1.0 on success else 0.0 (with ``physical_reward``, 0.0 also where the step's deepest contact reached
    half the clearance, or ``-press_penalty`` there). Terminates on success if ``terminate_on_success``; the 400-step
    limit is the registered TimeLimit.
    """

    metadata = {"render_modes": [], "render_fps": int(POLICY_HZ)}

    def __init__(self, **options: Any) -> None:
        super().__init__()
        self.config = EnvConfig.from_kwargs(**options)
        self.episode_config = self.config
        self.geometry = PegHoleGeometry(clearance_mm=self.config.clearance_mm)
        self.task = PegInHoleTask(self.geometry)

        self.sim = Simulation(PROFILES[self.config.controller_profile])
        client = self.sim.client  # the arms hold the client: they are the simulation layer's too
        base_quat = self.sim.quaternion_from_euler([0.0, 0.0, BASE_YAW])
        self._peg_offset_m = (0.0, 0.0)
        self.arms = (
            PandaArm(client, peg_urdf(self.geometry), [-BASE_SEPARATION_M / 2, 0.0, 0.0], base_quat, Q_HOME[PEG_ARM]),
            PandaArm(client, hole_urdf(self.geometry), [BASE_SEPARATION_M / 2, 0.0, 0.0], base_quat, Q_HOME[HOLE_ARM]),
        )
        self._clean_state = self.sim.save_state()

        self._fixed_rots = self._fixed_orientations() if self.config.cartesian_orientation == "fixed" else (None, None)
        self.home_poses = self._home_poses()
        arm_dim = arm_action_dim(self.config.action_space, self.config.cartesian_orientation == "fixed")
        self._arm_action_dim = arm_dim
        # Variable impedance: each arm's action is its pose lead, then as many stiffness components.
        self.stiffness_action_indices = (
            np.concatenate([np.arange(arm * arm_dim + arm_dim // 2, (arm + 1) * arm_dim) for arm in range(2)])
            if self.config.action_space == "variable_impedance" else np.zeros(0, dtype=int)
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2 * arm_dim,), dtype=np.float32)
        goal_box = spaces.Box(-GOAL_BOUND_M, GOAL_BOUND_M, shape=(6,), dtype=np.float32)
        obs_high = np.concatenate([self._arm_obs_high(arm) for arm in self.arms])
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(-obs_high, obs_high, dtype=np.float32),
                "achieved_goal": goal_box,
                "desired_goal": goal_box,
            }
        )
        self._desired_goal = self.task.desired_goal
        self.controllers: tuple = ()
        self._states: list = []
        self._step_count = 0
        self._max_penetration_m = 0.0
        self._max_penetration_inserted_m = 0.0
        self._disturbance_force = np.zeros(3)
        self._recorder: EpisodeRecorder | None = None
        self._last_recording: EpisodeRecording | None = None
        self._needs_reset = True

    # --- gymnasium API ---------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        start_state = self._check_start_state(options.pop("start_state", None))
        cfg = self.config.with_episode_options(options)
        self.episode_config = cfg
        rng = self.np_random

        profile = PROFILES[cfg.controller_profile]
        if profile != self.sim.profile:
            self.sim.set_profile(profile)
        offset = self.task.sample_peg_offset(rng, cfg.peg_offset_mm)
        if offset != self._peg_offset_m:
            self._reload_peg_arm(offset)
        # Restoring the state saved right after loading clears Bullet's contact caches (warm starts),
        # so an episode depends only on the seed and the actions, not on the episode before it.
        self.sim.restore_state(self._clean_state)

        limits = CONTROLLER_LIMITS[cfg.controller_profile]
        controllers = []
        for i, (arm, fixed_rot) in enumerate(zip(self.arms, self._fixed_rots)):
            start = self._sample_start(rng, arm, cfg.initial_offset)  # drawn either way: the seed's stream stays the same
            if start_state is None:
                arm.reset(start)
            else:
                arm.reset(start_state["q"][i], start_state["qd"][i])
            arm.set_velocity_limits(limits.velocity_limits)
            controllers.append(
                make_controller(
                    cfg.action_space, q_home=arm.q_home,
                    q_lower=arm.q_lower, q_upper=arm.q_upper, limits=limits, fixed_rot=fixed_rot,
                    joint_target=cfg.joint_target,
                )
            )
        self.controllers = tuple(controllers)
        self._disturbance_force = self.task.sample_disturbance(rng, cfg.disturbance_n)
        self._step_count = 0
        self._max_penetration_m = 0.0
        self._max_penetration_inserted_m = 0.0
        self._needs_reset = False

        self._states = [arm.read_state() for arm in self.arms]
        obs = self._observation()
        self._recorder = EpisodeRecorder(self._recording_meta(seed)) if cfg.record else None
        if self._recorder is not None:
            self._record_frame()
        info = self._info(obs["achieved_goal"], penetration_m=0.0, disturbance_active=False)
        return obs, info

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape} (got {a.shape})")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite (got {a.tolist()})")
        a = np.clip(a, -1.0, 1.0)
        d = self._arm_action_dim
        targets = [
            ctrl.set_action(a[arm_index * d : (arm_index + 1) * d], state)
            for arm_index, (ctrl, state) in enumerate(zip(self.controllers, self._states))
        ]

        disturbed = bool(self.task.disturbance_active(self._step_count)) and self.episode_config.disturbance_n > 0
        penetration = self._simulate(self.sim.profile.physics_steps(self._step_count), disturbed)
        self._step_count += 1

        self._states = [arm.read_state() for arm in self.arms]
        obs = self._observation()
        self._max_penetration_m = max(self._max_penetration_m, penetration)
        inserted = bool(self.task.is_success(obs["achieved_goal"], self._desired_goal))  # once per step
        if inserted:
            self._max_penetration_inserted_m = max(self._max_penetration_inserted_m, penetration)
        info = self._info(obs["achieved_goal"], penetration_m=penetration, disturbance_active=disturbed, success=inserted)
        success = info["is_success"]
        # compute_reward's value for this step's goals and info, without the goal distance once more:
        reward = self.task.sparse_reward(success, penetration if self.config.physical_reward else None,
                                         self.config.press_penalty)
        terminated = success and self.episode_config.terminate_on_success
        if self._recorder is not None:
            self._record_frame()
            self._recorder.add_step(
                action=a, reward=reward, success=success, disturbance_active=disturbed,
                penetration_mm=penetration * 1000.0,
                q_target=np.stack([t.get("q_target", np.full(7, np.nan)) for t in targets]),
            )
            self._last_recording = None
        if terminated:
            self._needs_reset = True
        return obs, reward, terminated, False, info

    def close(self) -> None:
        self.sim.close()

    def compute_reward(self, achieved_goal, desired_goal, info=None) -> np.ndarray | float:
        """The task's sparse reward (stateless, vectorised: HER relabels with it); with ``physical_reward``, also
        0.0 where the transition's deepest contact (``info["penetration_mm"]``, one info per goal) reached the
        physical bound (``-press_penalty`` there with that option). Without ``physical_reward`` the infos are ignored."""
        success = self.task.is_success(achieved_goal, desired_goal)
        depth_m = _penetrations_m(info, np.shape(success)) if self.config.physical_reward else None
        return self.task.sparse_reward(success, depth_m, self.config.press_penalty)

    def joint_state(self) -> dict[str, np.ndarray]:
        """Both arms' joint positions and velocities now (``{"q": (2, 7), "qd": (2, 7)}``, peg arm first): what
        ``reset(options={"start_state": ...})`` takes to start an episode here again."""
        return {"q": np.stack([s.q for s in self._states]), "qd": np.stack([s.qd for s in self._states])}

    # --- recordings ------------------------------------------------------------------------------

    def recording(self) -> EpisodeRecording | None:
        """The current (or last) episode's recording, if it was recorded (``record=True``)."""
        if self._recorder is None:
            return None
        if self._last_recording is None:
            self._last_recording = self._recorder.recording()
        return self._last_recording

    # --- internals -------------------------------------------------------------------------------

    def _simulate(self, n_physics_steps: int, disturbed: bool) -> float:
        """Run the controllers and physics for one policy step; returns the deepest penetration (m)."""
        penetration = 0.0
        peg_arm, hole_arm = self.arms
        for k in range(n_physics_steps):
            for i, (arm, ctrl) in enumerate(zip(self.arms, self.controllers)):
                # The first physics step uses the state read at the end of the last policy step; joint
                # position control needs no link state in between.
                state = self._states[i] if k == 0 else arm.read_state() if ctrl.needs_ee_state else arm.read_joint_state()
                dyn = arm.dynamics(state.q, mass=ctrl.needs_mass, jacobian=ctrl.needs_jacobian)
                arm.apply_torque(ctrl.torque(state, dyn))
            if disturbed:
                self.sim.push_link(peg_arm.body, TOOL_LINK, self._disturbance_force.tolist())
            self.sim.step()
            penetration = max(penetration, self.sim.max_penetration_m(peg_arm.body, hole_arm.body))
        return penetration

    def _observation(self) -> dict[str, np.ndarray]:
        parts = []
        for arm, s in zip(self.arms, self._states):
            # Scaled by the arm's limits, so every entry is O(1): raw torques (tens of N m) would swamp
            # the millimetre differences of the goal in the networks' inputs.
            parts += [s.q / Q_SCALE, s.qd / PANDA_VELOCITY_LIMITS, arm.applied_torque / PANDA_TORQUE_LIMITS,
                      s.ee_pos, canonical_quat(s.ee_quat)]  # ARM_OBS_LAYOUT's order
        return {
            "observation": np.concatenate(parts).astype(np.float32),
            "achieved_goal": self._achieved_goal().astype(np.float32),
            "desired_goal": self._desired_goal.astype(np.float32),
        }

    def _achieved_goal(self) -> np.ndarray:
        peg_pos, peg_rot = self.arms[PEG_ARM].tool_pose()
        hole_pos, hole_rot = self.arms[HOLE_ARM].tool_pose()
        return self.task.achieved_goal(peg_pos, peg_rot, hole_pos, hole_rot)

    def _info(self, achieved: np.ndarray, penetration_m: float, disturbance_active: bool,
              success: bool | None = None) -> dict[str, Any]:
        distance = float(self.task.goal_distance(achieved, self._desired_goal))
        if success is None:
            success = bool(self.task.is_success(achieved, self._desired_goal))  # the task's one definition
        return {
            "is_success": success,
            # Inserted now, and no contact so far in the episode sank deeper than the task allows while the
            # peg was inserted (envs.task.PegInHoleTask.physical): the success that counts at small clearance.
            "is_physical_success": success and self.task.physical(self._max_penetration_inserted_m),
            "goal_distance_mm": distance * 1000.0,
            "penetration_mm": penetration_m * 1000.0,
            "max_penetration_mm": self._max_penetration_m * 1000.0,  # deepest contact of the episode so far
            "max_penetration_inserted_mm": self._max_penetration_inserted_m * 1000.0,  # ... while inserted
            "step": self._step_count,
            "disturbance_active": disturbance_active,
            "disturbance_force_n": tuple(float(f) for f in self._disturbance_force),
            "peg_offset_mm": tuple(1000.0 * o for o in self._peg_offset_m),
            "controller_profile": self.episode_config.controller_profile,
        }

    @staticmethod
    def _arm_obs_high(arm: PandaArm) -> np.ndarray:
        """Bounds that hold by construction (in the scaled units of the observation): joint limits, the
        solver's speed cap (with a margin for the solver's tolerance), clipped torques, the reach of an arm
        0.65 m from the centre, unit quaternions."""
        q_bound = np.maximum(np.abs(arm.q_lower), np.abs(arm.q_upper)) / Q_SCALE
        return np.concatenate(
            [q_bound, 1.5 * SOLVER_SPEED_CAP / PANDA_VELOCITY_LIMITS, np.ones(7), np.full(3, 2.0), np.ones(4)]
        ).astype(np.float32)

    def _check_start_state(self, state: Any) -> dict[str, np.ndarray] | None:
        """``reset(options={"start_state": {"q": (2, 7), "qd": (2, 7)}})``: both arms' joint positions (rad,
        within the joint limits) and velocities (rad/s, within the solver's cap), peg arm first; the episode
        starts there instead of at a sampled start (e.g. a demonstration's state). Applied torques start at 0."""
        if state is None:
            return None
        if not isinstance(state, dict) or set(state) != {"q", "qd"}:
            raise ValueError(f"start_state must be a dict with keys ['q', 'qd'] (got {state!r:.200})")
        out = {}
        for key in ("q", "qd"):
            v = np.asarray(state[key], dtype=np.float64)
            if v.shape != (2, 7) or not np.all(np.isfinite(v)):
                raise ValueError(f"start_state.{key} must be 2 x 7 finite numbers (peg arm, hole arm) (got shape {v.shape})")
            out[key] = v
        for i, arm in enumerate(self.arms):
            if np.any(out["q"][i] < arm.q_lower - 1e-9) or np.any(out["q"][i] > arm.q_upper + 1e-9):
                raise ValueError(f"start_state.q[{i}] must lie within the joint limits "
                                 f"{np.round(arm.q_lower, 4).tolist()} .. {np.round(arm.q_upper, 4).tolist()} "
                                 f"(got {np.round(out['q'][i], 4).tolist()})")
        if np.any(np.abs(out["qd"]) > SOLVER_SPEED_CAP):
            raise ValueError(f"start_state.qd must be within +-{np.round(SOLVER_SPEED_CAP, 2).tolist()} rad/s per joint "
                             f"(got {np.round(out['qd'], 3).tolist()})")
        return out

    def _sample_start(self, rng: np.random.Generator, arm: PandaArm, initial_offset: float) -> np.ndarray:
        """``q = q_home * (1 + u)``, ``u ~ U(-initial_offset, initial_offset)`` per joint: a deviation of a
        fraction of each joint's initial value (the paper's "+-10% from the initial joint positions"),
        kept within the joint limits."""
        u = rng.uniform(-initial_offset, initial_offset, size=7)
        return np.clip(arm.q_home * (1.0 + u), arm.q_lower, arm.q_upper)

    def _fixed_orientations(self) -> tuple[np.ndarray, np.ndarray]:
        """For ``cartesian_orientation="fixed"``: each arm's home orientation turned (by the smallest
        rotation) so that its approach axis points along the line between the bases at the other arm."""
        rots = []
        for arm, direction in zip(self.arms, (np.array([1.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0]))):
            arm.reset(arm.q_home)
            home = arm.read_state().ee_rot
            rots.append(rotation_aligning(home[:, 2], direction) @ home)
        return tuple(rots)

    def _home_poses(self) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """Each arm's end-effector pose (position, rotation matrix) in its home configuration: the same for
        every episode and peg offset (the peg sits beyond the end-effector)."""
        poses = []
        for arm in self.arms:
            arm.reset(arm.q_home)
            state = arm.read_state()
            poses.append((state.ee_pos.copy(), state.ee_rot.copy()))
        return tuple(poses)

    def _reload_peg_arm(self, offset_m: tuple[float, float]) -> None:
        self.sim.remove_state(self._clean_state)
        self.arms[PEG_ARM].load(peg_urdf(self.geometry, offset_m))
        self._peg_offset_m = offset_m
        self._clean_state = self.sim.save_state()

    def _record_frame(self) -> None:
        peg_pos, peg_quat = self.arms[PEG_ARM].tool_pose_quat()
        hole_pos, hole_quat = self.arms[HOLE_ARM].tool_pose_quat()
        self._recorder.add_frame(
            q=np.stack([s.q for s in self._states]),
            ee_pose=np.stack([np.concatenate([s.ee_pos, s.ee_quat]) for s in self._states]),
            peg_pose=np.concatenate([peg_pos, peg_quat]),
            hole_pose=np.concatenate([hole_pos, hole_quat]),
        )

    def _recording_meta(self, seed: int | None) -> dict[str, Any]:
        cfg = self.episode_config
        return {
            "env_id": ENV_ID,
            "config": dataclasses.asdict(cfg),
            "seed": seed,
            "action_dim": int(self.action_space.shape[0]),
            "policy_dt_s": 1.0 / POLICY_HZ,
            "arms": [
                {"name": name, "base_position": arm.base_position.tolist(), "base_quat": arm.base_quat.tolist(),
                 "tool": "peg" if i == PEG_ARM else "hole"}
                for i, (name, arm) in enumerate(zip(ARM_NAMES, self.arms))
            ],
            "geometry": dataclasses.asdict(self.geometry),
            "disturbance_force_n": self._disturbance_force.tolist(),
            "peg_offset_m": list(self._peg_offset_m),
        }
