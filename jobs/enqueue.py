"""Validation and queueing of the two job kinds, training runs and evaluations. Nothing here imports torch or
SB3 (the API process uses it).

A job's config is validated before it is queued (``ValueError`` naming the field, the value and what is
allowed) and stored as the validated model's JSON, so what runs is exactly what was accepted.
"""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from jobs.config import TrainConfig
from jobs.evaluation import EvaluationConfig
from storage.db import Database
from storage.idempotency import KeyClaim
from storage.models import Job
from storage.queue import DEFAULT_MAX_ATTEMPTS, JobNotFound, enqueue, get_job


class InvalidJobConfig(ValueError):
    """A config that cannot be queued. ``errors``: one dict per problem (``loc``, ``msg``, ``input``)."""

    def __init__(self, message: str, errors: list[dict[str, Any]]) -> None:
        super().__init__(message)
        self.errors = errors


def _validate(model, data: dict[str, Any], what: str):
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errors = [{"loc": list(e["loc"]), "msg": e["msg"], "input": e.get("input")} for e in exc.errors(include_url=False)]
        lines = "; ".join(f"{'.'.join(map(str, e['loc'])) or what}: {e['msg']} (got {e['input']!r})" for e in errors)
        raise InvalidJobConfig(f"invalid {what}: {lines}", errors) from None


def validate_train_config(data: dict[str, Any]) -> TrainConfig:
    return _validate(TrainConfig, data, "training config")


def validate_evaluation_config(data: dict[str, Any]) -> EvaluationConfig:
    return _validate(EvaluationConfig, data, "evaluation config")


def total_timesteps(config: TrainConfig) -> int:
    preset = config.resolved_preset()
    budget = preset.budget
    return budget.total_timesteps if budget.total_timesteps is not None else budget.epochs * preset.env.max_episode_steps


def enqueue_training(
    db: Database, config: TrainConfig | dict[str, Any], *, priority: int = 0,
    max_attempts: int = DEFAULT_MAX_ATTEMPTS, sweep_id: int | None = None, study_id: int | None = None,
    idempotency: KeyClaim | None = None,
) -> Job:
    cfg = config if isinstance(config, TrainConfig) else validate_train_config(config)
    return enqueue(
        db, "train", cfg.model_dump(mode="json"), priority=priority, max_attempts=max_attempts,
        sweep_id=sweep_id, study_id=study_id, total_timesteps=total_timesteps(cfg), idempotency=idempotency,
        labels={"action_space": cfg.action_space, "clearance_mm": cfg.clearance_mm, "seed": cfg.seed, "preset": cfg.preset},
    )


def enqueue_evaluation(
    db: Database, config: EvaluationConfig | dict[str, Any], *, priority: int = 0, max_attempts: int = DEFAULT_MAX_ATTEMPTS,
    idempotency: KeyClaim | None = None,
) -> Job:
    cfg = config if isinstance(config, EvaluationConfig) else validate_evaluation_config(config)
    try:
        run = get_job(db, cfg.run_id)
    except JobNotFound:
        raise InvalidJobConfig(f"invalid evaluation config: run_id: no training run {cfg.run_id}",
                               [{"loc": ["run_id"], "msg": "no such training run", "input": cfg.run_id}]) from None
    if run.kind != "train":
        raise InvalidJobConfig(f"invalid evaluation config: run_id: job {cfg.run_id} is a {run.kind} job, not a training run",
                               [{"loc": ["run_id"], "msg": "not a training run", "input": cfg.run_id}])
    return enqueue(
        db, "evaluate", cfg.model_dump(mode="json"), priority=priority, max_attempts=max_attempts,
        run_id=cfg.run_id, total_timesteps=cfg.total_episodes,  # progress counts episodes here
        idempotency=idempotency,
    )
