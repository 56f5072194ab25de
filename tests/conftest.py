import gymnasium as gym
import pytest

import envs


@pytest.fixture
def make_env():
    """Make envs by id with options; closes them after the test."""
    made = []

    def _make(**options):
        env = gym.make(envs.ENV_ID, **options)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()
