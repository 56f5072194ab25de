"""A recorded episode: compact, versioned, serialisable; what the worker stores and the 3D replay plays.

Frames are the states after ``reset`` and after each step (``n_steps + 1`` of them); per-step arrays
(``action``, ``reward``, ...) have ``n_steps`` rows, row ``t`` being what step ``t`` did (it produced frame
``t + 1``). Poses are ``[x, y, z, qx, qy, qz, qw]`` (m, pybullet's xyzw quaternion), world frame.
Bytes are an ``.npz`` (float32 arrays, compressed) holding a JSON header with the format version.
"""

from __future__ import annotations

import dataclasses
import io
import json
from typing import Any

import numpy as np

FORMAT = "dualarm.episode"
VERSION = 2
READABLE_VERSIONS = (1, 2)  # version 1 had no q_target: it reads back as NaN

FRAME_FIELDS = {"q": (2, 7), "ee_pose": (2, 7), "peg_pose": (7,), "hole_pose": (7,)}
STEP_FIELDS = {"action": None, "reward": (), "success": (), "disturbance_active": (), "penetration_mm": (),
               "q_target": (2, 7)}
_BOOL_FIELDS = {"success", "disturbance_active"}


@dataclasses.dataclass
class EpisodeRecording:
    meta: dict[str, Any]
    q: np.ndarray  # (T+1, 2, 7) rad, arms in the order [peg arm, hole arm]
    ee_pose: np.ndarray  # (T+1, 2, 7)
    peg_pose: np.ndarray  # (T+1, 7) the peg link frame (its tip is peg_length_m along its z)
    hole_pose: np.ndarray  # (T+1, 7) the hole link frame
    action: np.ndarray  # (T, action_dim) in [-1, 1]
    reward: np.ndarray  # (T,)
    success: np.ndarray  # (T,) bool
    disturbance_active: np.ndarray  # (T,) bool
    penetration_mm: np.ndarray  # (T,) deepest contact penetration during the step
    # (T, 2, 7) rad: joint position control's target q_desired per arm as the policy set it (before the
    # controller's rate limit); NaN for the Cartesian spaces and in version-1 recordings.
    q_target: np.ndarray
    version: int = VERSION

    @property
    def n_steps(self) -> int:
        return int(self.action.shape[0])

    def validate(self) -> None:
        t = self.n_steps
        for name, shape in FRAME_FIELDS.items():
            arr = getattr(self, name)
            if arr.shape != (t + 1, *shape):
                raise ValueError(f"recording field {name} has shape {arr.shape}, expected {(t + 1, *shape)}")
        for name in STEP_FIELDS:
            arr = getattr(self, name)
            if arr.shape[0] != t:
                raise ValueError(f"recording field {name} has {arr.shape[0]} rows, expected {t}")

    def to_bytes(self) -> bytes:
        self.validate()
        header = {"format": FORMAT, "version": self.version, "meta": self.meta}
        arrays = {
            name: (getattr(self, name).astype(np.bool_) if name in _BOOL_FIELDS else getattr(self, name).astype(np.float32))
            for name in (*FRAME_FIELDS, *STEP_FIELDS)
        }
        buf = io.BytesIO()
        np.savez_compressed(buf, header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **arrays)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> EpisodeRecording:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            header = json.loads(npz["header"].tobytes().decode())
            if header.get("format") != FORMAT:
                raise ValueError(f"not a dualarm episode recording (format {header.get('format')!r})")
            if header.get("version") not in READABLE_VERSIONS:
                raise ValueError(
                    f"episode recording version {header.get('version')!r} not supported (this reads {list(READABLE_VERSIONS)})"
                )
            arrays = {name: npz[name] for name in (*FRAME_FIELDS, *STEP_FIELDS) if name in npz.files}
        if "q_target" not in arrays:  # version 1
            arrays["q_target"] = np.full((arrays["action"].shape[0], 2, 7), np.nan, dtype=np.float32)
        rec = cls(meta=header["meta"], version=header["version"], **arrays)
        rec.validate()
        return rec

    def goal_distance_mm(self) -> np.ndarray:
        """(T+1,) the task's goal distance (mm, L1 over the 6 goal coordinates) at every frame, from the recorded
        peg and hole poses: the same number the env reports as ``info["goal_distance_mm"]``."""
        from envs.assets import PegHoleGeometry
        from envs.rotations import quat_to_matrix
        from envs.task import PegInHoleTask

        task = PegInHoleTask(PegHoleGeometry(**self.meta["geometry"]))
        out = np.empty(len(self.peg_pose))
        for i, (peg, hole) in enumerate(zip(self.peg_pose.astype(np.float64), self.hole_pose.astype(np.float64))):
            achieved = task.achieved_goal(peg[:3], quat_to_matrix(peg[3:]), hole[:3], quat_to_matrix(hole[3:]))
            out[i] = task.goal_distance(achieved, task.desired_goal) * 1000.0
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (lists of floats), e.g. for an API response."""
        out: dict[str, Any] = {"format": FORMAT, "version": self.version, "meta": self.meta}
        for name in (*FRAME_FIELDS, *STEP_FIELDS):
            arr = getattr(self, name)
            if name in _BOOL_FIELDS:
                out[name] = arr.astype(bool).tolist()
            elif name == "q_target" and np.isnan(arr).all():
                out[name] = None  # not joint position control (JSON has no NaN)
            else:
                out[name] = np.round(arr.astype(np.float64), 6).tolist()
        return out


class EpisodeRecorder:
    """Accumulates frames and steps during an episode."""

    def __init__(self, meta: dict[str, Any]) -> None:
        self.meta = meta
        self.frames: dict[str, list] = {name: [] for name in FRAME_FIELDS}
        self.steps: dict[str, list] = {name: [] for name in STEP_FIELDS}

    def add_frame(self, **frame: np.ndarray) -> None:
        for name in FRAME_FIELDS:
            self.frames[name].append(np.asarray(frame[name], dtype=np.float32))

    def add_step(self, **step: Any) -> None:
        for name in STEP_FIELDS:
            self.steps[name].append(step[name])

    def recording(self) -> EpisodeRecording:
        frames = {name: np.stack(v) for name, v in self.frames.items()}
        action_dim = int(self.meta.get("action_dim", 0))
        steps = {
            "action": np.array(self.steps["action"], dtype=np.float32).reshape(-1, action_dim),
            "reward": np.array(self.steps["reward"], dtype=np.float32),
            "success": np.array(self.steps["success"], dtype=np.bool_),
            "disturbance_active": np.array(self.steps["disturbance_active"], dtype=np.bool_),
            "penetration_mm": np.array(self.steps["penetration_mm"], dtype=np.float32),
            "q_target": np.array(self.steps["q_target"], dtype=np.float32).reshape(-1, 2, 7),
        }
        return EpisodeRecording(meta=dict(self.meta), **frames, **steps)
