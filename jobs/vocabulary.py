"""The closed sets of names of the domain, each defined once.

A ``Literal`` where the set is a type of a field or parameter (pydantic and FastAPI turn it into an enum of
the OpenAPI document); the tuple beside it is ``get_args`` of it, for messages and loops. ``JobStatus`` is a
``StrEnum``: its members are the strings stored in the database.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Literal, get_args


class JobStatus(StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"


FINISHED = frozenset({JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.CANCELLED})  # terminal: nothing changes them
UNFINISHED = frozenset({JobStatus.QUEUED, JobStatus.RUNNING})
JobStatusName = Literal[tuple(s.value for s in JobStatus)]  # the same, as a field type


class StudyStatus(StrEnum):
    """A study's state, derived from its jobs (``app.services.studies``); not stored."""

    QUEUED = "queued"
    RUNNING = "running"
    FINISHED = "finished"  # every job planned has finished
    CANCELLED = "cancelled"


STUDY_ENDED = frozenset({StudyStatus.FINISHED, StudyStatus.CANCELLED})
StudyStatusName = Literal[tuple(s.value for s in StudyStatus)]

DEFAULT_MAX_ATTEMPTS = 3  # attempts before a job ends failed, where a request names none

JobKind = Literal["train", "evaluate"]
JOB_KINDS = get_args(JobKind)

PresetName = Literal["paper", "fast", "demos", "recipe", "smoke"]
PRESET_NAMES = get_args(PresetName)

EvalKind = Literal["standard", "disturbance", "peg_offset", "transfer", "disturbance_recovery"]
EVAL_KINDS = get_args(EvalKind)

StudyName = Literal["paper", "paper-reduced", "smoke"]  # the built-in study definitions, jobs/studies/<name>.toml
STUDY_NAMES = get_args(StudyName)
StudyPanel = Literal["learning", "disturbance", "peg_offset", "q_desired", "transfer"]  # the report's panels
STUDY_PANELS = get_args(StudyPanel)
StudyEvaluation = Literal["disturbance", "peg_offset", "transfer"]  # the panels fed by evaluations queued per run
STUDY_EVALUATIONS = get_args(StudyEvaluation)
# a claim's verdict (app.services.study_report, docs/STUDIES.md): inconclusive where the data cannot decide it
Verdict = Literal["reproduced", "refuted", "inconclusive", "pending"]
VERDICTS: tuple[str, ...] = get_args(Verdict)

Checkpoint = Literal["final", "latest", "best"]  # the models a run stores
CHECKPOINTS = get_args(Checkpoint)
ModelChoice = Literal["auto", "final", "latest", "best"]  # what an evaluation may use; auto: final, else latest
MODEL_CHOICES = get_args(ModelChoice)

# the series of a run that is its success: its evaluations' physical share (inserted, no contact deeper than the task
# allows); what its best and final, the runs table, the sweep curves and the study report read by default
SUCCESS_METRIC = "eval/physical_success_rate"

XAxis = Literal["env_steps", "epoch"]
X_AXES = get_args(XAxis)

Curriculum = Literal["none", "start_spread"]
CURRICULA = get_args(Curriculum)

InitModel = Literal["best", "final"]  # the model of another run a fine-tune starts from (init_from_model)
INIT_MODELS = get_args(InitModel)

RunSortColumn = Literal["id", "created_at", "started_at", "finished_at", "status", "action_space", "clearance_mm",
                        "seed", "preset", "latest_success_rate", "timesteps_done"]
RUN_SORT_COLUMNS = get_args(RunSortColumn)
RunSort = Literal[tuple(RUN_SORT_COLUMNS) + tuple(f"-{c}" for c in RUN_SORT_COLUMNS)]  # "-": descending

GridKey = Literal["action_space", "clearance_mm", "seed", "preset", "initial_offset", "disturbance_n", "peg_offset_mm",
                  "cartesian_orientation", "joint_target", "demonstrations", "curriculum", "demo_batch_share",
                  "bc_weight", "bc_on_samples", "bc_pretrain_steps", "dagger_rounds", "dagger_episodes", "demo_starts", "critic_layer_norm", "normalize_observations", "joint_residual", "q_filter", "physical_reward",
                  "terminate_on_press", "press_penalty",
                  "clearance_mm_start", "clearance_switch_at", "init_from_run", "init_from_model",
                  "init_optimizers", "actor_freeze_steps", "anchor_weight"]
GRID_KEYS = get_args(GridKey)

BundleModels = Literal["needed", "all"]  # the models a bundle carries (app.services.bundles)
BUNDLE_MODELS = get_args(BundleModels)
# What an import does with a bundle's unfinished jobs: queue them from the start, or take them in cancelled
# (a bundle brought in for its finished runs, e.g. a fine-tune's source, starts no work here).
ImportUnfinished = Literal["queue", "cancel"]
IMPORT_UNFINISHED = get_args(ImportUnfinished)

ArtifactKind = Literal["model", "checkpoint_model", "replay_buffer", "counters", "best_model", "recording"]

WorkerStatus = Literal["idle", "busy", "stopping", "stopped"]
