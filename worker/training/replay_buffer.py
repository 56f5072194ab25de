"""Checkpoints of the filled part of the replay buffer, and the resume that restores them.

SB3's ``save_replay_buffer`` pickles the whole buffer object, preallocated arrays and all (plus one empty info
dict per slot): a run's first checkpoint costs the buffer's full capacity whether it holds 10,000 transitions
or 800,000. This writes only the first ``size`` rows of every array (all of them once the buffer has wrapped)
with the HER bookkeeping (episode starts and lengths, the write position) into one uncompressed ``.npz``, and
restores them into the fresh buffer of a loaded model. Sizes measured: docs/BENCHMARKS.md ("Replay buffer
checkpoints"). Infos are not stored by a plain HER buffer (``copy_info_dict`` off: ``compute_reward`` ignores
them); ``ContactHerReplayBuffer`` (the env's ``physical_reward``) keeps one number of each, stored as a row array.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np
from stable_baselines3 import HerReplayBuffer

from jobs.artifacts import RunLayout

FORMAT, VERSION = "dualarm.replay_buffer", 1
FILE_NAME = RunLayout.REPLAY_BUFFER
LEGACY_FILE_NAME = RunLayout.LEGACY_REPLAY_BUFFER  # SB3's pickle: checkpoints written before this module still resume
ROW_ARRAYS = ("actions", "rewards", "dones", "timeouts", "ep_start", "ep_length")


class ContactHerReplayBuffer(HerReplayBuffer):
    """A HER buffer that keeps, of each transition's info, what the env's ``physical_reward`` needs to relabel it:
    ``penetration_mm`` (the step's deepest contact). SB3 passes the kept infos to ``compute_reward`` for every
    relabelled goal (``copy_info_dict``); one small dict per row rather than the env's whole info."""

    INFO_KEYS = ("penetration_mm",)

    def __init__(self, *args, **kwargs) -> None:
        kwargs["copy_info_dict"] = True
        super().__init__(*args, **kwargs)

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        # "TimeLimit.truncated" is read by SB3's own add (a time limit is not a terminal state); kept rows need only
        # INFO_KEYS (the time limits are the ``timeouts`` array).
        kept = [{**{k: float(info[k]) for k in self.INFO_KEYS},
                 "TimeLimit.truncated": bool(info.get("TimeLimit.truncated", False))} for info in infos]
        super().add(obs, next_obs, action, reward, done, kept)

    def info_rows(self, n: int) -> dict[str, np.ndarray]:
        """The first ``n`` rows' kept infos as arrays ``(n, n_envs)``, per key."""
        return {k: np.array([[row[e].get(k, 0.0) for e in range(self.n_envs)] for row in self.infos[:n]], dtype=np.float64)
                for k in self.INFO_KEYS}

    def set_info_rows(self, arrays: dict[str, np.ndarray]) -> None:
        n = len(next(iter(arrays.values())))
        for i in range(n):
            for e in range(self.n_envs):
                self.infos[i, e] = {k: float(arrays[k][i, e]) for k in self.INFO_KEYS}


def filled_rows(buffer: HerReplayBuffer) -> int:
    return buffer.buffer_size if buffer.full else buffer.pos


def save_filled(buffer: HerReplayBuffer, path: Path) -> int:
    """Write the filled rows of ``buffer`` to ``path`` (atomically: a temp file, then a rename). Returns bytes."""
    contact = isinstance(buffer, ContactHerReplayBuffer)
    if buffer.copy_info_dict and not contact:
        raise ValueError("a HER buffer that copies info dicts cannot be checkpointed by rows (its infos are not stored)")
    n = filled_rows(buffer)
    arrays = {name: getattr(buffer, name)[:n] for name in ROW_ARRAYS}
    if contact:
        arrays.update({f"infos.{k}": v for k, v in buffer.info_rows(n).items()})
    arrays.update({f"observations.{k}": v[:n] for k, v in buffer.observations.items()})
    arrays.update({f"next_observations.{k}": v[:n] for k, v in buffer.next_observations.items()})
    header = {"format": FORMAT, "version": VERSION, "rows": n, "buffer_size": buffer.buffer_size, "n_envs": buffer.n_envs,
              "pos": int(buffer.pos), "full": bool(buffer.full), "current_ep_start": buffer._current_ep_start.tolist()}
    tmp = Path(f"{path}.tmp")
    with open(tmp, "wb") as f:
        np.savez(f, header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **arrays)
    os.replace(tmp, path)
    return path.stat().st_size


def load_filled(buffer: HerReplayBuffer, path: Path) -> None:
    """Restore rows saved by ``save_filled`` into ``buffer`` (a fresh buffer of the same capacity)."""
    with np.load(path, allow_pickle=False) as npz:
        header = json.loads(npz["header"].tobytes().decode())
        if header.get("format") != FORMAT or header.get("version") != VERSION:
            raise ValueError(f"{path} is not a {FORMAT} version {VERSION} file (got {header.get('format')!r} "
                             f"version {header.get('version')!r})")
        if header["buffer_size"] != buffer.buffer_size or header["n_envs"] != buffer.n_envs:
            raise ValueError(f"{path} holds a buffer of {header['buffer_size']} x {header['n_envs']} transitions; "
                             f"this model's holds {buffer.buffer_size} x {buffer.n_envs}")
        n = header["rows"]
        for name in ROW_ARRAYS:
            getattr(buffer, name)[:n] = npz[name]
        for k in buffer.observations:
            buffer.observations[k][:n] = npz[f"observations.{k}"]
            buffer.next_observations[k][:n] = npz[f"next_observations.{k}"]
        if isinstance(buffer, ContactHerReplayBuffer):
            missing = [k for k in buffer.INFO_KEYS if f"infos.{k}" not in npz.files]
            if missing:
                raise ValueError(f"{path} holds no {', '.join(missing)} per transition, which this run's reward "
                                 "(physical_reward) relabels with")
            buffer.set_info_rows({k: npz[f"infos.{k}"] for k in buffer.INFO_KEYS})
    buffer.pos, buffer.full = header["pos"], header["full"]
    buffer._current_ep_start = np.asarray(header["current_ep_start"], dtype=np.int64)


def legacy_size_bytes(buffer: HerReplayBuffer) -> int:
    """What SB3's pickle of this buffer weighs (for the benchmark beside ``save_filled``)."""
    import pickle

    out = io.BytesIO()
    env, buffer.env = buffer.env, None
    try:
        pickle.dump(buffer, out, protocol=pickle.HIGHEST_PROTOCOL)
    finally:
        buffer.env = env
    return out.tell()
