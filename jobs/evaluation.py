"""The evaluation config: which run, which kind of evaluation, its settings and sizes (docs/QUEUE.md).

``disturbance_recovery`` is the paper's disturbance protocol (Fig. 7): each setting is the largest force (N);
every episode draws its force's magnitude uniformly from [0, setting] and its direction uniformly on the
sphere, pushes the peg from step 10 to 40, and ends at the first insertion; its duration is the step of that
insertion, or the step limit where it never inserts. ``episodes`` disturbances x ``cycles`` test cycles per
setting (the paper: 60 x 3), every one from its own start.

The kinds and what their settings mean are described with the evaluation function,
``worker.training.evaluation``; this module only validates (the API process uses it) and declares the one
record every evaluation episode has, ``EpisodeResult``: the worker produces it, ``storage.models.EvaluationEpisode``
stores it (tests/test_records.py checks the columns against its fields) and the API serves it
(``app.schemas.EvaluationEpisodeOut`` is it plus the recording's id).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

from envs.config import DISTURBANCE_N_MAX, PEG_OFFSET_MM_MAX
from jobs.vocabulary import EvalKind, ModelChoice

MAX_EPISODES = 20_000  # one evaluation job: the paper's disturbance study is 60 x 3 per setting


class EvaluationConfig(BaseModel):
    """An evaluation of training run ``run_id``."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)  # as jobs.config._Strict

    run_id: int = Field(ge=1)
    kind: EvalKind
    settings: list[float] = Field(
        default_factory=list, max_length=64,
        description="disturbance: forces in N; disturbance_recovery: the largest force in N (each episode draws its "
                    "own in [0, setting]); peg_offset: offsets in mm; standard / transfer: none",
    )
    episodes: int = Field(default=10, ge=1, le=1000, description="episodes per setting (and per test cycle)")
    cycles: int = Field(default=1, ge=1, le=100, description="test cycles: each setting runs episodes x cycles episodes, "
                                                              "each from its own start (the paper's disturbance study: 3)")
    seed: int = Field(default=0, ge=0, le=2**31 - 1)
    record: int = Field(default=0, ge=0, le=1000, description="record the first N episodes of each setting (for replay)")
    model: ModelChoice = Field(
        default="auto", description="auto: the final model if the run finished, else its latest checkpoint"
    )

    @model_validator(mode="after")
    def _check_settings(self):
        if self.kind in ("standard", "transfer"):
            if self.settings:
                raise ValueError(f"settings must be empty for kind {self.kind!r} (got {self.settings})")
        else:
            if not self.settings:
                unit = "offsets in mm" if self.kind == "peg_offset" else "forces in N"
                raise ValueError(f"settings must list the {unit} for kind {self.kind!r} (got [])")
            top = PEG_OFFSET_MM_MAX if self.kind == "peg_offset" else DISTURBANCE_N_MAX
            for value in self.settings:
                if not 0.0 <= value <= top:
                    raise ValueError(f"settings: each value must be in [0, {top:g}] for kind {self.kind!r} (got {value})")
            if len(set(self.settings)) != len(self.settings):
                raise ValueError(f"settings must not repeat a value (got {self.settings})")
        total = len(self.setting_values) * self.episodes_per_setting
        if total > MAX_EPISODES:
            raise ValueError(f"settings x episodes x cycles makes {total} episodes; at most {MAX_EPISODES} are allowed")
        return self

    @property
    def episodes_per_setting(self) -> int:
        return self.episodes * self.cycles

    @property
    def total_episodes(self) -> int:
        return len(self.setting_values) * self.episodes_per_setting

    @property
    def ends_at_success(self) -> bool:
        """Whether an episode stops at its first insertion (the disturbance protocol's durations)."""
        return self.kind == "disturbance_recovery"

    @property
    def setting_values(self) -> list[float]:
        return list(self.settings) if self.settings else [0.0]

    @property
    def record_per_setting(self) -> int:
        return min(self.record, self.episodes_per_setting)


class EpisodeResult(BaseModel):
    """One finished evaluation episode, in one setting: the record declared once (module docstring)."""

    model_config = ConfigDict(frozen=True, from_attributes=True)

    setting: float = Field(description="the setting's value: the force in N, the offset in mm, 0 for standard/transfer")
    episode: int = Field(description="the episode's index in its setting (episodes x cycles)")
    seed: int = Field(description="the episode's reset seed (the evaluation's seed + episode)")
    success: bool = Field(description="inserted at the episode's last step")
    episode_length: int = Field(description="policy steps the episode ran")
    first_success_step: int | None = Field(description="the step of its first insertion; null if it never inserted")
    final_goal_distance_mm: float = Field(description="the goal distance at the last step")
    ee_offset_mm: float | None = Field(
        description="disturbance kinds: the largest distance the push moved the peg arm's end-effector from the "
                    "undisturbed episode's path")
    physical_success: bool | None = Field(
        None, description="inserted at the last step with no contact deeper than half the clearance while inserted "
                          "(the success that counts); null on rows stored before it")
    max_penetration_mm: float | None = Field(None, description="the episode's deepest contact penetration")
    max_penetration_inserted_mm: float | None = Field(None, description="the deepest while the peg was inserted")
    disturbance_n: float | None = Field(
        None, description="the push's force, N (disturbance kinds; disturbance_recovery draws it per episode)")
    reference_success: bool | None = Field(
        None, description="disturbance kinds: the same start without the push ended in a physical insertion")
