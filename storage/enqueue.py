"""Queueing of the two job kinds, training runs and evaluations, through ``storage.queue.enqueue``: the config
is validated first (``jobs.validation``) and stored as the validated model's JSON. Nothing here imports torch
or SB3 (the API process uses it).
"""

from __future__ import annotations

from typing import Any, Callable

from jobs.artifacts import run_artifact_key
from jobs.config import RUN_IDENTITY, TrainConfig
from jobs.evaluation import EvaluationConfig
from jobs.validation import InvalidInput, total_timesteps, validate_evaluation_config, validate_train_config
from jobs.vocabulary import DEFAULT_MAX_ATTEMPTS, FINISHED
from storage.db import Database
from storage.idempotency import KeyClaim
from storage.models import Job
from storage.queue import JobNotFound, enqueue, get_job


def enqueue_training(
    db: Database, config: TrainConfig | dict[str, Any], *, priority: int = 0,
    max_attempts: int = DEFAULT_MAX_ATTEMPTS, sweep_id: int | None = None, study_id: int | None = None,
    idempotency: KeyClaim | None = None, model_exists: Callable[[str], bool] | None = None,
) -> Job:
    """Queue a training run: ``config`` a validated TrainConfig (or a subclass such as the API's create body:
    only TrainConfig's fields are stored) or a dict, validated here. ``model_exists`` (an artifact key's check):
    see ``check_init_source``."""
    cfg = config if isinstance(config, TrainConfig) else validate_train_config(config)
    check_init_source(db, cfg, model_exists)
    return enqueue(
        db, "train", cfg.model_dump(mode="json", include=set(TrainConfig.model_fields)), priority=priority, max_attempts=max_attempts,
        sweep_id=sweep_id, study_id=study_id, total_timesteps=total_timesteps(cfg), idempotency=idempotency,
        labels={k: getattr(cfg, k) for k in RUN_IDENTITY},
    )


def check_init_source(db: Database, cfg: TrainConfig, model_exists: Callable[[str], bool] | None = None) -> None:
    """A fine-tune's source (``init_from_run``): a training run whose policy has this run's structure. With
    ``model_exists`` (the artifact store's check of a key), a finished source must hold the model the fine-tune
    starts from (``init_from_model``): an imported bundle carries only the models it was exported with. Whether
    an unfinished source's model exists is the worker's to find when the run starts (it may have it by then)."""
    if cfg.init_from_run is None:
        return
    loc = ["init_from_run"]
    try:
        source = get_job(db, cfg.init_from_run)
    except JobNotFound:
        raise InvalidInput(f"invalid training config: init_from_run: no training run {cfg.init_from_run}",
                           [{"loc": loc, "msg": "no such training run", "input": cfg.init_from_run}]) from None
    if source.kind != "train":
        raise InvalidInput(f"invalid training config: init_from_run: job {cfg.init_from_run} is a {source.kind} job, "
                           "not a training run", [{"loc": loc, "msg": "not a training run", "input": cfg.init_from_run}])
    theirs, ours = validate_train_config(source.config).policy_structure(), cfg.policy_structure()
    differ = [k for k in ours if ours[k] != theirs[k]]
    if differ:
        what = "; ".join(f"{k}: run {cfg.init_from_run} {theirs[k]!r}, this run {ours[k]!r}" for k in differ)
        msg = f"run {cfg.init_from_run}'s policy has another structure ({what}): a fine-tune needs the same"
        raise InvalidInput(f"invalid training config: init_from_run: {msg}", [{"loc": loc, "msg": msg, "input": cfg.init_from_run}])
    if model_exists is not None and source.status in FINISHED:
        _check_source_model(cfg, source.status, model_exists)


def _check_source_model(cfg: TrainConfig, status: str, model_exists: Callable[[str], bool]) -> None:
    held = [m for m in ("best", "final") if model_exists(run_artifact_key(cfg.init_from_run, m))]
    if cfg.init_from_model in held:
        return
    has = f"it has the {held[0]} model only" if held else "it has no model"
    msg = (f"run {cfg.init_from_run} is {status} without a {cfg.init_from_model} model ({has}; a bundle exported with "
           f"models=needed carries only the models its queued evaluations read): init_from_model must name a model "
           f"the run has")
    raise InvalidInput(f"invalid training config: init_from_model: {msg}",
                       [{"loc": ["init_from_model"], "msg": msg, "input": cfg.init_from_model}])


def enqueue_evaluation(
    db: Database, config: EvaluationConfig | dict[str, Any], *, priority: int = 0, max_attempts: int = DEFAULT_MAX_ATTEMPTS,
    idempotency: KeyClaim | None = None,
) -> Job:
    cfg = config if isinstance(config, EvaluationConfig) else validate_evaluation_config(config)
    try:
        run = get_job(db, cfg.run_id)
    except JobNotFound:
        raise InvalidInput(f"invalid evaluation config: run_id: no training run {cfg.run_id}",
                               [{"loc": ["run_id"], "msg": "no such training run", "input": cfg.run_id}]) from None
    if run.kind != "train":
        raise InvalidInput(f"invalid evaluation config: run_id: job {cfg.run_id} is a {run.kind} job, not a training run",
                               [{"loc": ["run_id"], "msg": "not a training run", "input": cfg.run_id}])
    return enqueue(
        db, "evaluate", cfg.model_dump(mode="json"), priority=priority, max_attempts=max_attempts,
        run_id=cfg.run_id, total_timesteps=cfg.total_episodes,  # progress counts episodes here
        idempotency=idempotency,
    )
