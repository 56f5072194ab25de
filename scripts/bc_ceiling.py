"""The behaviour-cloning ceiling: an actor fitted to the oracle's demonstrations alone, no RL, on fresh episodes.

The run's own machinery (``worker.training.train.build_model`` with the recipe's options, the demonstrations'
own HER buffer, ``DemoSAC.pretrain_bc``): N oracle episodes from the demonstration seeds, ``--steps`` cloning steps
of batch 256, then deterministic episodes from ``--seed`` (default 5000000: the fresh episodes every learned
number is read against). Two fits from the same demonstrations, side by side: on HER-relabelled samples (what
``bc_pretrain_steps`` sees in a run, 4 relabelled goals per real one) and on the demonstrations' own goals only.

    .venv/bin/python scripts/bc_ceiling.py --action-space cartesian_impedance [--demonstrations 100] [--steps 10000]
        [--episodes 50] [--normalize/--no-normalize] [--joint-residual] [--joint-target absolute|delta]
        [--hide velocity,torque] [--joint-action joint|cartesian]

``--hide`` zeroes those parts of both arms' observation (joint velocities, applied torques) in the
demonstrations and in the evaluation alike: a probe of causal confusion (de Haan et al. 2019): the applied
torque of a position controller encodes the previous target, so a clone can predict the next action from it
and fail in closed loop, where that target is its own.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch

from envs.config import JOINT_TARGETS
from envs.dual_arm_env import ARM_OBS_DIM, ARM_OBS_LAYOUT
from envs.controllers import CartesianImpedanceController
from envs.oracle import INSERTIONS, JOINT_LEADS, MEETINGS, InsertionOracle, _scale_into_unit
from jobs.config import TrainConfig
from worker.training.demonstrations import add_oracle_demonstrations
from worker.training.policy import FastPolicy
from worker.training.train import build_model, make_demo_buffer, make_env


HIDEABLE = {"velocity": ARM_OBS_LAYOUT["q_dot"], "torque": ARM_OBS_LAYOUT["torque"]}


class HideFeatures(gym.ObservationWrapper):
    """Zeroes the named parts of both arms' observation (the space is unchanged)."""

    def __init__(self, env: gym.Env, parts: list[str]) -> None:
        super().__init__(env)
        self.mask = np.ones(2 * ARM_OBS_DIM, dtype=np.float32)
        for part in parts:
            for arm in range(2):
                s = HIDEABLE[part]
                self.mask[arm * ARM_OBS_DIM + s.start : arm * ARM_OBS_DIM + s.stop] = 0.0

    def observation(self, obs: dict) -> dict:
        return {**obs, "observation": obs["observation"] * self.mask}


class CartesianJointAction(gym.Wrapper):
    """Joint position's controller behind a Cartesian action: per arm a lead ``(dp_max a[:3], drot_max a[3:6])``
    (Cartesian impedance's scale) made a joint target the way the oracle makes its own, ``J(q)^+ dx`` plus the
    null-space pull toward home, at the set-point's rate limit. A probe of where joint position's clone fails:
    in the map from the observation to ``J(q)^+ dx`` (then this clone inserts as a Cartesian one does) or in
    the joint-position controller's closed loop (then it fails here too). Not the paper's action space."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (12,), np.float32)

    def step(self, action):
        u = self.env.unwrapped
        joint = []
        for arm_index in range(2):
            a = np.asarray(action[6 * arm_index: 6 * arm_index + 6], dtype=np.float64)
            dx = np.concatenate([CartesianImpedanceController.dp_max * a[:3], CartesianImpedanceController.drot_max * a[3:]])
            joint.append(InsertionOracle._to_action(u.controllers[arm_index], u.arms[arm_index], u._states[arm_index],
                                                    dx, compliant=False))
        return self.env.step(np.concatenate(joint).astype(np.float32))


class CartesianLabelOracle(InsertionOracle):
    """The oracle labelling ``CartesianJointAction``'s actions: its pose errors as Cartesian impedance's."""

    @staticmethod
    def _to_action(ctrl, arm, state, dx, compliant, full_lead=False):
        return np.concatenate([_scale_into_unit(dx[:3] / CartesianImpedanceController.dp_max),
                               _scale_into_unit(dx[3:] / CartesianImpedanceController.drot_max)])


class _Tee:
    def __init__(self, *buffers) -> None:
        self.buffers = buffers

    def add(self, *args, **kwargs) -> None:
        for b in self.buffers:
            b.add(*args, **kwargs)


def evaluate(model, env, episodes: int, first_seed: int) -> tuple[int, int, float]:
    policy = FastPolicy(model)
    ended, physical, distances = 0, 0, []
    for i in range(episodes):
        obs, info = env.reset(seed=first_seed + i)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.predict(obs, deterministic=True)[0])
            done = terminated or truncated
        ended += bool(info["is_success"])
        physical += bool(info["is_physical_success"])
        distances.append(info["goal_distance_mm"])
    return ended, physical, float(np.median(distances))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--action-space", required=True)
    parser.add_argument("--clearance-mm", type=float, default=2.0)
    parser.add_argument("--demonstrations", type=int, default=100)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=5_000_000)
    parser.add_argument("--normalize", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--joint-residual", action="store_true")
    parser.add_argument("--joint-target", default="absolute", choices=JOINT_TARGETS,
                        help="joint position's action: the target itself (the paper's) or a change of it")
    parser.add_argument("--meeting", default="start", choices=MEETINGS, help="the oracle's meeting pose (envs.oracle)")
    parser.add_argument("--joint-lead", default="rate", choices=JOINT_LEADS, help="the oracle's joint-position lead (envs.oracle)")
    parser.add_argument("--demo-noise", type=float, default=0.0, help="DART noise on the demonstrations' executed actions")
    parser.add_argument("--insertion", default="latch", choices=INSERTIONS, help="the oracle's insertion rule (envs.oracle)")
    parser.add_argument("--joint-action", default="joint", choices=["joint", "cartesian"],
                        help="joint_position: the policy's action is the joint target (the paper's) or a Cartesian "
                             "lead the env wrapper turns into one through J(q)^+ (a probe, CartesianJointAction)")
    parser.add_argument("--hide", default="", help=f"comma-separated parts of the observation to zero: {', '.join(HIDEABLE)}")
    args = parser.parse_args()
    hide = [p for p in args.hide.split(",") if p]
    if unknown := [p for p in hide if p not in HIDEABLE]:
        parser.error(f"--hide: {unknown} not among {list(HIDEABLE)}")
    torch.set_num_threads(1)
    options = dict(action_space=args.action_space, clearance_mm=args.clearance_mm, seed=0, preset="demos",
                   demonstrations=args.demonstrations, demo_batch_share=0.5, normalize_observations=args.normalize,
                   joint_residual=args.joint_residual, joint_target=args.joint_target)
    config = TrainConfig(**options)
    preset = config.resolved_preset()
    env = make_env(config, preset)
    cartesian = args.joint_action == "cartesian"
    if cartesian:
        if args.action_space != "joint_position" or args.joint_residual:
            parser.error("--joint-action cartesian: joint_position only, without --joint-residual")
        env = CartesianJointAction(env)
    if hide:
        env = HideFeatures(env, hide)
    fits = {}
    for label, n_goals in (("HER-relabelled samples", preset.sac.n_sampled_goal), ("own goals only", 0)):
        model = build_model(config, preset, env, "cpu")
        buffer = make_demo_buffer(model, config, preset)
        buffer.n_sampled_goal, buffer.her_ratio = n_goals, 1 - 1.0 / (n_goals + 1)
        model.attach_demonstrations(buffer)
        fits[label] = (model, buffer)
    start = time.perf_counter()
    stats = add_oracle_demonstrations(next(iter(fits.values()))[0], env, args.demonstrations, seed=0,
                                      buffer=_Tee(*(b for _, b in fits.values())), meeting=args.meeting, joint_lead=args.joint_lead, insertion=args.insertion,
                                      noise=args.demo_noise, oracle_class=CartesianLabelOracle if cartesian else InsertionOracle)
    print(f"{args.action_space}, {args.clearance_mm:g} mm: {stats.successes}/{stats.episodes} demonstrations inserted "
          f"({stats.env_steps} env steps, {time.perf_counter() - start:.0f} s); standardised inputs: {args.normalize}; "
          f"joint_residual: {args.joint_residual}; joint target: {args.joint_target}; meeting: {args.meeting}; joint lead: {args.joint_lead}; "
          f"demo noise: {args.demo_noise:g}; insertion: {args.insertion}; hidden: {hide or 'none'}; joint action: {args.joint_action}")
    for label, (model, _) in fits.items():
        start = time.perf_counter()
        loss = model.pretrain_bc(args.steps, preset.sac.batch_size)
        fit_s = time.perf_counter() - start
        ended, physical, dist = evaluate(model, env, args.episodes, args.seed)
        print(f"  {label:<24} loss {loss:.2e} after {args.steps} steps ({fit_s:.0f} s): inserted at the end "
              f"{ended}/{args.episodes}, physical {physical}/{args.episodes}, median final goal distance {dist:.1f} mm "
              f"(seeds {args.seed}..{args.seed + args.episodes - 1})")
    env.close()


if __name__ == "__main__":
    main()
