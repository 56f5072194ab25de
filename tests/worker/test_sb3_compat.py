"""A tiny real SAC + HER run on the env: its API is what stable-baselines3 expects."""

import gymnasium as gym
import numpy as np

import envs


def test_sac_with_her_runs_on_the_env(tmp_path):
    import torch
    from stable_baselines3 import SAC, HerReplayBuffer

    torch.set_num_threads(1)
    env = gym.make(envs.ENV_ID, action_space="cartesian_impedance", max_episode_steps=30)
    model = SAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        learning_starts=60,
        batch_size=32,
        policy_kwargs={"net_arch": [32, 32]},
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=100)
    assert model.num_timesteps == 100
    # HER relabelled rewards through the env's vectorised compute_reward: sample and check them.
    batch = model.replay_buffer.sample(64)
    rewards = env.unwrapped.compute_reward(
        batch.next_observations["achieved_goal"].numpy(), batch.next_observations["desired_goal"].numpy(), None
    )
    assert np.array_equal(rewards, batch.rewards.numpy().ravel())
    path = tmp_path / "model.zip"
    model.save(path)
    # (A HER model needs its env to load; a plain-loadable export is the training issue's concern.)
    loaded = SAC.load(path, env=env)
    obs, _ = env.reset(seed=0)
    action, _ = loaded.predict(obs, deterministic=True)
    assert env.action_space.contains(action.astype(np.float32))
    env.close()
