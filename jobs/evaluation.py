"""The evaluation config: which run, which kind of evaluation, its settings and sizes (docs/QUEUE.md).

The kinds and what their settings mean are described with the evaluation function,
``worker.training.evaluation``; this module only validates (the API process uses it).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

from envs.config import DISTURBANCE_N_MAX, PEG_OFFSET_MM_MAX
from jobs.vocabulary import EvalKind, ModelChoice


class EvaluationConfig(BaseModel):
    """An evaluation of training run ``run_id``."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)  # as jobs.config._Strict

    run_id: int = Field(ge=1)
    kind: EvalKind
    settings: list[float] = Field(
        default_factory=list, max_length=64,
        description="disturbance: forces in N; peg_offset: offsets in mm; standard / transfer: none",
    )
    episodes: int = Field(default=10, ge=1, le=1000, description="episodes per setting")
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
                unit = "forces in N" if self.kind == "disturbance" else "offsets in mm"
                raise ValueError(f"settings must list the {unit} for kind {self.kind!r} (got [])")
            top = DISTURBANCE_N_MAX if self.kind == "disturbance" else PEG_OFFSET_MM_MAX
            for value in self.settings:
                if not 0.0 <= value <= top:
                    raise ValueError(f"settings: each value must be in [0, {top:g}] for kind {self.kind!r} (got {value})")
            if len(set(self.settings)) != len(self.settings):
                raise ValueError(f"settings must not repeat a value (got {self.settings})")
        return self

    @property
    def setting_values(self) -> list[float]:
        return list(self.settings) if self.settings else [0.0]

    @property
    def record_per_setting(self) -> int:
        return min(self.record, self.episodes)
