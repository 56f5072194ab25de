"""Where a job's files live, in a run directory and in the artifact store: the one place that knows the layout.

A run writes into its folder (``RunLayout``; ``runs/<id>/`` in the store, ``run_prefix``): ``config.json``,
``metrics.jsonl``, ``model.zip`` (the final model), and ``checkpoints/latest/`` (model, replay buffer,
counters: what a resume needs) and ``checkpoints/best/`` (the model at its best evaluation, its counters).
The training function, the worker, the API and the scripts all take their paths from here. An evaluation
writes its recordings under ``evaluations/<id>/``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping
from pathlib import PurePath, PurePosixPath
from typing import ClassVar

from jobs.vocabulary import CHECKPOINTS, ArtifactKind, Checkpoint, ModelChoice


@dataclasses.dataclass(frozen=True)
class RunLayout:
    """The files of a run's folder, under ``root``: a local run directory (``RunLayout(run_dir)``: the training
    function writes it, the scripts read it) or, relative (``RunLayout()``), the same names under
    ``runs/<id>/`` in the artifact store."""

    root: PurePath = PurePosixPath()
    MODEL: ClassVar[str] = "model.zip"
    COUNTERS: ClassVar[str] = "counters.json"
    REPLAY_BUFFER: ClassVar[str] = "replay_buffer.npz"
    LEGACY_REPLAY_BUFFER: ClassVar[str] = "replay_buffer.pkl"  # SB3's pickle, in checkpoints before replay_buffer.npz
    LABELLED_STATES: ClassVar[str] = "labelled_states.npz"  # a DAgger run's labels (dagger_rounds), beside the buffer
    DEMO_BUFFER: ClassVar[str] = "demo_buffer.npz"  # the demonstrations' own buffer (demo_batch_share > 0), its filled rows
    DEMO_TRAJECTORIES: ClassVar[str] = "demo_trajectories.npz"  # the inserted demonstrations' states (demo_starts > 0)

    @property
    def model(self):
        """The final model (plain ``SAC.load``)."""
        return self.root / self.MODEL

    @property
    def config(self):
        return self.root / "config.json"

    @property
    def metrics(self):
        return self.root / "metrics.jsonl"

    @property
    def checkpoints(self):
        return self.root / "checkpoints"

    @property
    def latest(self):
        """What a resume needs: model, replay buffer, counters."""
        return self.checkpoints / "latest"

    @property
    def best(self):
        """The model at the best evaluation, and its counters."""
        return self.checkpoints / "best"

    def checkpoint_model(self, which: Checkpoint):
        return {"final": self.model, "latest": self.latest / self.MODEL, "best": self.best / self.MODEL}[which]


_RELATIVE = RunLayout()
# Inside a run's folder (the training function writes these paths; the worker registers them).
RUN_FILES: dict[str, str] = {
    "model": str(_RELATIVE.model),
    "checkpoint_model": str(_RELATIVE.latest / RunLayout.MODEL),
    "replay_buffer": str(_RELATIVE.latest / RunLayout.REPLAY_BUFFER),
    "counters": str(_RELATIVE.latest / RunLayout.COUNTERS),
    "best_model": str(_RELATIVE.best / RunLayout.MODEL),
}
CHECKPOINT_FILES: dict[str, ArtifactKind] = {"final": "model", "latest": "checkpoint_model", "best": "best_model"}
assert set(CHECKPOINT_FILES) == set(CHECKPOINTS)


def run_prefix(run_id: int) -> str:
    return f"runs/{run_id}"


def counters_key(run_id: int, which: Checkpoint) -> str:
    """The key of the counters saved with checkpoint ``which`` (``latest`` or ``best``; the final model has none)."""
    folder = {"latest": _RELATIVE.latest, "best": _RELATIVE.best}[which]
    return f"{run_prefix(run_id)}/{folder / RunLayout.COUNTERS}"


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


def rekey(key: str, runs: Mapping[int, int], evaluations: Mapping[int, int]) -> str:
    """The key of a job's file once its job has another id (a bundle imported into another database):
    ``runs/<id>/...`` through ``runs``, ``evaluations/<id>/...`` through ``evaluations``."""
    top, _, rest = key.partition("/")
    ident, _, tail = rest.partition("/")
    table = {"runs": runs, "evaluations": evaluations}.get(top)
    if table is None or not ident.isdigit() or int(ident) not in table or not tail:
        raise ValueError(f"{key!r} is not a file of one of the jobs given (runs/<id>/... or evaluations/<id>/...)")
    return f"{top}/{table[int(ident)]}/{tail}"


def travels(key: str, models: Iterable[Checkpoint]) -> bool:
    """Whether a finished job's file goes into a bundle that carries the models ``models``: a run's config,
    metrics and counters and the models asked for, an evaluation's recordings. Never the latest checkpoint
    (what a resume needs: its replay buffer runs to hundreds of MB) nor a replay's ``.viser`` export (a
    cache, made again when asked)."""
    top, _, rest = key.partition("/")
    tail = rest.partition("/")[2]
    if top == "evaluations":
        return not tail.endswith(".viser")
    if top != "runs" or tail.startswith(f"{_RELATIVE.latest}/"):
        return False
    kept = {str(_RELATIVE.model): "final", str(_RELATIVE.best / RunLayout.MODEL): "best"}
    return tail not in kept or kept[tail] in set(models)


def model_candidates(choice: ModelChoice | None) -> tuple[Checkpoint, ...]:
    """The checkpoints to try, in order, for a model choice: ``auto`` (or none given) is the final model, else
    the latest checkpoint (a run still training, or stopped)."""
    if choice in (None, "auto"):
        return ("final", "latest")
    return (choice,)


def evaluation_model(run_id: int, choice: ModelChoice | None, exists: Callable[[str], bool]) -> Checkpoint:
    """Which of run ``run_id``'s models an evaluation with model ``choice`` reads, given which keys ``exists``:
    the first of ``model_candidates(choice)`` there, except that ``best`` of a run that never inserted in an
    evaluation (so it has no best model) but has finished is its final model. The worker loads it; a bundle
    carries it for an evaluation still queued. FileNotFoundError naming what is missing."""
    if choice == "best" and not exists(run_artifact_key(run_id, "best")) and exists(run_artifact_key(run_id, "final")):
        return "final"
    candidates = model_candidates(choice)
    for which in candidates:
        if exists(run_artifact_key(run_id, which)):
            return which
    keys = [run_artifact_key(run_id, c) for c in candidates]
    if len(candidates) > 1:
        raise FileNotFoundError(f"run {run_id} has neither a final model nor a checkpoint yet (looked for {', '.join(keys)})")
    raise FileNotFoundError(f"run {run_id} has no {choice} model ({keys[0]} is missing)")
