"""A job's config, validated before it is queued: ``ValueError`` (``InvalidInput``) naming the field, the
value and what is allowed. Pure: nothing here touches a database (``storage.enqueue`` queues what this accepted,
as the validated model's JSON, so what runs is exactly what was accepted) or imports torch or SB3.
"""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from jobs.config import TrainConfig
from jobs.evaluation import EvaluationConfig


class InvalidInput(ValueError):
    """Input that cannot be accepted, the project's one invalid-input exception (a sweep's grid and a study's
    definition raise its subclasses): ``errors``, one dict per problem (``loc``, ``msg``, ``input``), and a
    message that names them. ``loc`` is relative to what was validated (a config, a grid, a definition), or
    starts at the request (``body``, ``query``, ``path``, ``header``); the API answers a 422 with the list."""

    def __init__(self, message: str, errors: list[dict[str, Any]]) -> None:
        super().__init__(message)
        self.errors = errors

    @classmethod
    def one(cls, loc: list, msg: str, value: Any = None, message: str | None = None) -> "InvalidInput":
        """One problem: ``loc`` names the field, ``msg`` what is wrong, ``value`` what was given."""
        return cls(message or msg, [{"loc": list(loc), "msg": msg, "input": value}])

    def under(self, *prefix: str) -> "InvalidInput":
        """The same problems, their ``loc`` inside ``prefix`` (a grid's keys under ``grid``, ...)."""
        return InvalidInput(str(self), [{**e, "loc": [*prefix, *e["loc"]]} for e in self.errors])


def _validate(model, data: dict[str, Any], what: str):
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errors = [{"loc": list(e["loc"]), "msg": e["msg"], "input": e.get("input")} for e in exc.errors(include_url=False)]
        lines = "; ".join(f"{'.'.join(map(str, e['loc'])) or what}: {e['msg']} (got {e['input']!r})" for e in errors)
        raise InvalidInput(f"invalid {what}: {lines}", errors) from None


def validate_train_config(data: dict[str, Any]) -> TrainConfig:
    return _validate(TrainConfig, data, "training config")


def validate_evaluation_config(data: dict[str, Any]) -> EvaluationConfig:
    return _validate(EvaluationConfig, data, "evaluation config")


def total_timesteps(config: TrainConfig) -> int:
    preset = config.resolved_preset()
    budget = preset.budget
    return budget.total_timesteps if budget.total_timesteps is not None else budget.epochs * preset.env.max_episode_steps
