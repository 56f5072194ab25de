"""Checkpoints of the filled part of the replay buffer, and the resume that restores them.

SB3's ``save_replay_buffer`` pickles the whole buffer object, preallocated arrays and all (plus one empty info
dict per slot): a run's first checkpoint costs the buffer's full capacity whether it holds 10,000 transitions
or 800,000. This writes only the first ``size`` rows of every array (all of them once the buffer has wrapped)
with the HER bookkeeping (episode starts and lengths, the write position) into one uncompressed ``.npz``, and
restores them into the fresh buffer of a loaded model. Sizes measured: docs/BENCHMARKS.md ("Replay buffer
checkpoints"). Infos are not stored: the project's HER buffers do not copy info dicts (``copy_info_dict`` off),
and ``compute_reward`` ignores them.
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


def filled_rows(buffer: HerReplayBuffer) -> int:
    return buffer.buffer_size if buffer.full else buffer.pos


def save_filled(buffer: HerReplayBuffer, path: Path) -> int:
    """Write the filled rows of ``buffer`` to ``path`` (atomically: a temp file, then a rename). Returns bytes."""
    if buffer.copy_info_dict:
        raise ValueError("a HER buffer that copies info dicts cannot be checkpointed by rows (its infos are not stored)")
    n = filled_rows(buffer)
    arrays = {name: getattr(buffer, name)[:n] for name in ROW_ARRAYS}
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
