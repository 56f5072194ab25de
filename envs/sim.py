"""The simulation facade: owns one ``BulletClient`` (no global pybullet state), its timing and contacts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pybullet
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

POLICY_HZ = 60.0


class CachedBulletClient(BulletClient):
    """A ``BulletClient`` that keeps each bound function after its first use. ``BulletClient`` binds the
    client id into a new ``functools.partial`` on every attribute access (~4% of a profiled Cartesian step's
    time, ~66 accesses per policy step); the bound functions never change (``disconnect``, which
    resets the id, is not kept)."""

    def __getattr__(self, name):
        attribute = super().__getattr__(name)
        if name != "disconnect":
            self.__dict__[name] = attribute
        return attribute


@dataclasses.dataclass(frozen=True)
class PhysicsProfile:
    """Physics timing of a controller profile.

    ``physics_hz`` is the control and physics step rate (torques are recomputed every physics step from
    the latest state). ``solver_substeps`` splits each physics step inside Bullet (same torque held),
    which halves the depth the peg sinks into the hole walls under load without changing the control
    rate (see docs/ENVIRONMENT.md, "Contacts").
    """

    physics_hz: float
    solver_substeps: int

    @property
    def dt(self) -> float:
        return 1.0 / self.physics_hz

    def physics_steps(self, policy_step: int) -> int:
        """Physics steps in policy step ``policy_step`` (0-based).

        240 Hz / 60 Hz = 4 every step; 1000 Hz / 60 Hz = 16.67, so the counts cycle 16, 17, 17 and the
        policy runs at exactly 60 Hz on average (50 physics steps per 3 policy steps).
        """
        per = self.physics_hz / POLICY_HZ
        return int(np.floor((policy_step + 1) * per + 1e-9) - np.floor(policy_step * per + 1e-9))


class Simulation:
    """A PyBullet world in DIRECT mode with gravity, a table plane at z = 0 and deterministic pairs."""

    def __init__(self, profile: PhysicsProfile) -> None:
        self.client = CachedBulletClient(connection_mode=pybullet.DIRECT)
        self.client.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.client.setGravity(0.0, 0.0, -9.81)
        self.table = self.client.loadURDF("plane.urdf", [0.0, 0.0, 0.0], useFixedBase=True)
        self.profile = profile
        self.set_profile(profile)

    def set_profile(self, profile: PhysicsProfile) -> None:
        self.profile = profile
        self.client.setPhysicsEngineParameter(
            fixedTimeStep=profile.dt,
            numSubSteps=profile.solver_substeps,
            deterministicOverlappingPairs=1,
        )

    def step(self) -> None:
        self.client.stepSimulation()

    def quaternion_from_euler(self, rpy) -> tuple[float, float, float, float]:
        return self.client.getQuaternionFromEuler(list(rpy))

    def push_link(self, body: int, link: int, force) -> None:
        """Apply ``force`` (N, world frame) at ``link``'s centre of mass for the next physics step."""
        com = self.client.getLinkState(body, link)[0]
        self.client.applyExternalForce(body, link, list(force), com, self.client.WORLD_FRAME)

    def max_penetration_m(self, body_a: int, body_b: int) -> float:
        """Deepest penetration (m, >= 0) among the current contacts between two bodies."""
        contacts = self.client.getContactPoints(bodyA=body_a, bodyB=body_b)
        if not contacts:
            return 0.0
        # contact[8] is the signed contact distance: negative means interpenetration.
        return max(0.0, -min(c[8] for c in contacts))

    def save_state(self) -> int:
        return self.client.saveState()

    def restore_state(self, state_id: int) -> None:
        self.client.restoreState(stateId=state_id)

    def remove_state(self, state_id: int) -> None:
        self.client.removeState(state_id)

    def close(self) -> None:
        try:
            self.client.disconnect()
        except pybullet.error:
            pass  # already disconnected
