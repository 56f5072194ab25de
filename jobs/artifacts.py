"""Where a job's files live in the artifact store: the one place that knows the layout.

A run writes into its folder ``runs/<id>/`` (``run_prefix``): ``model.zip`` (the final model), and
``checkpoints/latest/`` (model, replay buffer, counters: what a resume needs) and ``checkpoints/best/``
(the model at its best evaluation). An evaluation writes its recordings under ``evaluations/<id>/``.
"""

from __future__ import annotations

from jobs.vocabulary import CHECKPOINTS, ArtifactKind, Checkpoint, ModelChoice

# Inside a run's folder (the training function writes these paths; the worker registers them).
RUN_FILES: dict[str, str] = {
    "model": "model.zip",
    "checkpoint_model": "checkpoints/latest/model.zip",
    "replay_buffer": "checkpoints/latest/replay_buffer.npz",
    "counters": "checkpoints/latest/counters.json",
    "best_model": "checkpoints/best/model.zip",
}
CHECKPOINT_FILES: dict[str, ArtifactKind] = {"final": "model", "latest": "checkpoint_model", "best": "best_model"}
assert set(CHECKPOINT_FILES) == set(CHECKPOINTS)


def run_prefix(run_id: int) -> str:
    return f"runs/{run_id}"


def evaluation_prefix(evaluation_id: int) -> str:
    return f"evaluations/{evaluation_id}"


def run_artifact_key(run_id: int, which: ArtifactKind | Checkpoint) -> str:
    """The key of one of a run's files: a checkpoint name (``final``, ``latest``, ``best``) or an artifact kind."""
    kind = CHECKPOINT_FILES.get(which, which)
    if kind not in RUN_FILES:
        raise ValueError(f"which must be one of {sorted({*CHECKPOINT_FILES, *RUN_FILES})} (got {which!r})")
    return f"{run_prefix(run_id)}/{RUN_FILES[kind]}"


def recording_key(evaluation_id: int, setting: float, episode: int) -> str:
    return f"{evaluation_prefix(evaluation_id)}/episodes/setting{setting:g}_episode{episode}.npz"


def reference_key(recording: str) -> str:
    """The recording of a disturbance episode's undisturbed reference (same start, no push): beside it."""
    return f"{recording}.reference.npz"


def viser_key(recording: str) -> str:
    """The `.viser` export of a recorded episode: beside its recording, so it is deleted with it (SQLite may
    reuse a deleted episode's id: a key by id could serve another episode's replay)."""
    return f"{recording}.viser"


def model_candidates(choice: ModelChoice | None) -> tuple[Checkpoint, ...]:
    """The checkpoints to try, in order, for a model choice: ``auto`` (or none given) is the final model, else
    the latest checkpoint (a run still training, or stopped)."""
    if choice in (None, "auto"):
        return ("final", "latest")
    return (choice,)
