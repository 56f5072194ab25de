"""The dual-arm peg-in-hole environment (PyBullet + gymnasium). Imports nothing of ours above it."""

from gymnasium.envs.registration import register, registry

from envs.config import ACTION_SPACES, CONTROLLER_PROFILES, ENV_ID, EnvConfig

MAX_EPISODE_STEPS = 400

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="envs.dual_arm_env:DualArmPegInHoleEnv", max_episode_steps=MAX_EPISODE_STEPS)

__all__ = ["ACTION_SPACES", "CONTROLLER_PROFILES", "ENV_ID", "EnvConfig", "MAX_EPISODE_STEPS"]
