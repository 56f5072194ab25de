"""Sweeps: the create body and the sweep."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field

from app.schemas.common import MaxAttempts, Priority
from jobs.vocabulary import GridKey


class SweepCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    name: str | None = Field(default=None, max_length=200)
    base: dict[str, Any] = Field(description="training config keys shared by every run (action_space, preset, ...)")
    grid: dict[GridKey, Annotated[list[Any], Field(max_length=1000)]] = Field(
        description="per key, the values to combine, e.g. {\"action_space\": [...], \"clearance_mm\": [2, 0.5], \"seed\": [0, 1]}",
        min_length=1, max_length=8,
    )
    priority: int = Priority
    max_attempts: int = MaxAttempts

class SweepOut(BaseModel):
    id: int
    name: str | None
    base: dict[str, Any]
    grid: dict[str, list[Any]]
    created_at: dt.datetime
    run_ids: list[int]
    status_counts: dict[str, int]
