"""Shared pieces of the API's bodies: the queue fields, pages, error bodies."""

from __future__ import annotations

from typing import Any, Generic, TypeVar

from pydantic import BaseModel, ConfigDict, Field

from jobs.vocabulary import DEFAULT_MAX_ATTEMPTS


T = TypeVar("T")

PROVENANCE = ("what ran the latest attempt: code (git commit, +dirty, or the package version), python, torch, "
              "stable-baselines3, gymnasium, pybullet, numpy, host, platform, device, torch_threads, worker; null before it ran")

Priority = Field(default=0, ge=-1000, le=1000, description="higher runs first")

MaxAttempts = Field(default=DEFAULT_MAX_ATTEMPTS, ge=1, le=10, description="attempts before the job ends failed")

class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)

class Page(BaseModel, Generic[T]):
    items: list[T]
    total: int
    limit: int
    offset: int

class ErrorOut(BaseModel):
    """The body of every error but 422: what went wrong, in words."""

    detail: str

class ValidationErrorItem(BaseModel):
    type: str
    loc: list[str | int]
    msg: str
    input: Any = None

class ValidationErrorOut(BaseModel):
    """The body of every 422 (FastAPI's shape): one item per problem, naming the field (``loc``)."""

    detail: list[ValidationErrorItem]
    message: str | None = Field(None, description="all problems in one line, where the config's validation made them")
