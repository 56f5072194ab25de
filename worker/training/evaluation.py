"""Evaluation of a trained policy in the paper's robustness settings (no database; the worker stores results).

Kinds (one env setting per value, ``episodes`` episodes each, deterministic actions):
- ``standard``: the run's own env (no disturbance, no peg offset); one setting, 0.
Every episode reports its deepest contact penetration and whether its success was physical (no contact
deeper than half the clearance while inserted: ``info["is_physical_success"]``, docs/ENVIRONMENT.md).
- ``disturbance``: an external force of each magnitude (N) on the peg during steps [10, 40) (the paper's
  Fig. 7/8). Each episode also reports how far the push moved the peg arm's end-effector: the largest
  distance between its path and the path of the same episode (same seed) without the force (the reference),
  over the push and the ``OFFSET_MARGIN_STEPS`` after it (later, the two episodes differ by what the policy
  did, not by the push); and whether that undisturbed reference itself ended in a physical insertion.
- ``peg_offset``: the peg displaced sideways on its end-effector by each offset (mm), unknown to the policy.
- ``disturbance_recovery``: the paper's protocol (``jobs.evaluation``): per episode a force of a magnitude
  drawn uniformly from [0, setting] N (``disturbance_magnitude``) during steps [10, 40), the episode ending at
  its first insertion; the end-effector offset as for ``disturbance`` (the undisturbed episode from the same
  start is the reference), the force drawn reported as ``disturbance_n``.
- ``transfer``: the ``real_safe`` controller profile (1 kHz, safety limits) with the paper's 5% initial
  joint deviation; one setting, 0.
Episode ``i`` of every setting starts from the same seed (``seed + i``; ``i`` runs over episodes x cycles),
so settings differ only in the setting.
"""

from __future__ import annotations

from typing import Callable, Iterable

import gymnasium as gym
import numpy as np
import envs
from envs.recording import EpisodeRecording
from envs.task import DISTURBANCE_STEPS
from jobs.evaluation import EpisodeResult, EvaluationConfig

TRANSFER_INITIAL_OFFSET = 0.05  # the paper's 5% initial joint deviation for the transfer study
OFFSET_MARGIN_STEPS = 20  # the end-effector offset is measured over the push and this many steps after it


def disturbance_magnitude(setting: float, seed: int) -> float:
    """The force (N) of a ``disturbance_recovery`` episode: uniform in [0, setting], drawn from its seed alone
    (so the same episode of another evaluation, or of another run, gets the same force)."""
    return float(np.random.default_rng([seed, 7]).uniform(0.0, setting))


def episode_options(kind: str, setting: float, seed: int = 0) -> dict:
    """``reset(options=...)`` for one setting of an evaluation kind (``seed``: the episode's)."""
    if kind == "disturbance":
        return {"disturbance_n": setting}
    if kind == "disturbance_recovery":
        return {"disturbance_n": disturbance_magnitude(setting, seed)}
    if kind == "peg_offset":
        return {"peg_offset_mm": setting}
    if kind == "transfer":
        return {"controller_profile": "real_safe", "initial_offset": TRANSFER_INITIAL_OFFSET}
    return {}


def run_episode(model, env: gym.Env, seed: int, options: dict) -> tuple[dict, EpisodeRecording | None, int | None, int]:
    obs, info = env.reset(seed=seed, options=options)
    terminated = truncated = False
    steps, first_success = 0, None
    while not (terminated or truncated):
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        if info["is_success"] and first_success is None:
            first_success = steps
    return info, env.unwrapped.recording(), first_success, steps


def evaluate(
    model,
    env: gym.Env,
    config: EvaluationConfig,
    *,
    done: Iterable[tuple[float, int]] = (),
    on_episode: Callable[[EpisodeResult, EpisodeRecording | None, EpisodeRecording | None], None],
    stop_requested: Callable[[], bool] = lambda: False,
) -> bool:
    """Run every (setting, episode) not in ``done``, handing each result (and, for the first ``config.record``
    episodes of a setting, its recording and that of its undisturbed reference, where the kind has one) to
    ``on_episode`` as it finishes. Returns False if a stop request ended it early (resume by passing the
    finished pairs as ``done``)."""
    finished = set(done)
    # seed -> the undisturbed episode (disturbance only): its end-effector path, its success, and its recording
    # where the episode is one that is recorded (the others' recordings are not kept: 180 per paper evaluation)
    references: dict[int, tuple[np.ndarray, bool, EpisodeRecording | None]] = {}
    need_path = config.kind in ("disturbance", "disturbance_recovery")
    for setting in config.setting_values:
        for episode in range(config.episodes_per_setting):
            if (setting, episode) in finished:
                continue
            if stop_requested():
                return False
            seed = config.seed + episode
            options = episode_options(config.kind, setting, seed)
            keep = episode < config.record_per_setting
            info, recording, first_success, steps = run_episode(model, env, seed, {**options, "record": keep or need_path})
            ee_offset = reference = reference_success = None
            if need_path:
                if seed not in references:
                    ref_info, ref, _, _ = run_episode(model, env, seed, {"disturbance_n": 0.0, "record": True})
                    references[seed] = (ref.ee_pose[:, 0, :3].copy(), bool(ref_info["is_physical_success"]), ref if keep else None)
                ref_path, reference_success, reference = references[seed]
                ee_offset = push_offset_mm(recording.ee_pose[:, 0, :3], ref_path)
            result = EpisodeResult(
                setting=setting, episode=episode, seed=seed, success=bool(info["is_success"]), episode_length=steps,
                first_success_step=first_success, final_goal_distance_mm=float(info["goal_distance_mm"]),
                ee_offset_mm=ee_offset, physical_success=bool(info["is_physical_success"]),
                max_penetration_mm=float(info["max_penetration_mm"]),
                max_penetration_inserted_mm=float(info["max_penetration_inserted_mm"]),
                disturbance_n=options.get("disturbance_n"), reference_success=reference_success,
            )
            on_episode(result, recording if keep else None, reference if keep else None)
    return True


def push_offset_mm(path: np.ndarray, reference: np.ndarray) -> float:
    """Largest distance (mm) between an end-effector path and its reference's over the push window and the
    ``OFFSET_MARGIN_STEPS`` after it (frame ``t`` is the state after ``t`` steps; frame 0 the reset), within
    the frames both have (an episode that ended at its insertion is shorter)."""
    start, end = DISTURBANCE_STEPS
    n = min(len(path), len(reference), end + OFFSET_MARGIN_STEPS + 1)
    if n <= start:
        return 0.0
    return float(np.max(np.linalg.norm(path[start:n] - reference[start:n], axis=1)) * 1000.0)


def summarize(results: list[EpisodeResult], kind: str) -> list[dict]:
    """Per setting: episodes, success rate and physical success rate, mean episode length (and mean
    first-success step), mean end-effector offset (disturbance), the deepest penetration (of any episode, and
    of the successes while inserted). Rows stored before penetration was recorded count as unknown (None)."""
    out = []
    for setting in sorted({r.setting for r in results}):
        rs = [r for r in results if r.setting == setting]
        firsts = [r.first_success_step for r in rs if r.first_success_step is not None]
        offsets = [r.ee_offset_mm for r in rs if r.ee_offset_mm is not None]
        known = [r for r in rs if r.physical_success is not None]
        inserted_pen = [r.max_penetration_inserted_mm for r in known if r.success]
        out.append(
            {
                "setting": setting,
                "episodes": len(rs),
                "success_rate": float(np.mean([r.success for r in rs])),
                "physical_success_rate": float(np.mean([r.physical_success for r in known])) if known else None,
                "max_penetration_mm": float(max(r.max_penetration_mm for r in known)) if known else None,
                "max_penetration_successes_mm": float(max(inserted_pen)) if inserted_pen else None,
                "mean_episode_length": float(np.mean([r.episode_length for r in rs])),
                "mean_first_success_step": float(np.mean(firsts)) if firsts else None,
                "mean_final_goal_distance_mm": float(np.mean([r.final_goal_distance_mm for r in rs])),
                "mean_ee_offset_mm": float(np.mean(offsets)) if offsets else None,
            }
        )
    return out


def make_eval_env(env_options: dict, max_episode_steps: int, config: EvaluationConfig | None = None) -> gym.Env:
    """The env an evaluation runs in: the run's own options; one that ends at success where ``config`` says so."""
    if config is not None and config.ends_at_success:
        env_options = {**env_options, "terminate_on_success": True}
    return gym.make(envs.ENV_ID, max_episode_steps=max_episode_steps, **env_options)
