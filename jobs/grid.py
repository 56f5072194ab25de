"""A grid of training runs: every combination of some run options over a base config, each validated.

Sweeps (``POST /api/sweeps``) and studies (``jobs.study``) both expand their grids here.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any, Sequence

from jobs.config import TrainConfig, lay_over
from jobs.validation import InvalidInput, validate_train_config
from jobs.vocabulary import GRID_KEYS


class GridError(InvalidInput):
    """A grid that cannot be expanded: ``loc`` names the key (relative to the grid)."""

    def __init__(self, loc: list, message: str, value: Any) -> None:
        super().__init__(message, [{"loc": list(loc), "msg": message, "input": value}])


@dataclasses.dataclass(frozen=True)
class Case:
    """Options for the grid's runs whose options match ``only`` (a study's ``[[run_for]]`` table), laid over
    the base and the grid's values; ``loc`` is where they are given, for the errors they cause."""

    only: dict[str, list]
    options: dict[str, Any]
    loc: tuple = ()


def applies(only: dict[str, list[Any]], run_config: dict[str, Any]) -> bool:
    """Whether a run's options (its config's JSON, or the options it was made from) match ``only``."""
    return all(run_config.get(key) in values for key, values in only.items())


def grid_size(grid: dict[str, list]) -> int:
    return math.prod(len(v) for v in grid.values())  # exact integers: numpy's int64 product can wrap


def expand_grid(base: dict[str, Any], grid: dict[str, list], max_runs: int, *, limit_name: str,
                cases: Sequence[Case] = ()) -> list[TrainConfig]:
    """Every combination of ``grid`` over ``base``, each with the options of the ``cases`` it matches (matched
    on the base and the combination; a later case wins a key), each validated (all or nothing). ``GridError``
    for an unknown key, an empty list, a key in both, or more than ``max_runs`` runs (``limit_name``: the
    setting that sets it, for the message); ``InvalidInput`` naming the combination for an invalid run, an
    error caused by a case's option located at the case (``[*case.loc, key]``)."""
    for key, values in grid.items():
        if key not in GRID_KEYS:
            raise GridError([key], f"grid keys must be among {list(GRID_KEYS)} (got {key!r})", key)
        if not values:
            raise GridError([key], "each grid key needs at least one value", values)
        if key in base:
            raise GridError([key], f"{key!r} is both in the base and in the grid: give it in one of them", key)
    size = grid_size(grid)
    if size > max_runs:
        raise GridError([], f"the grid makes {size} runs; at most {max_runs} are allowed ({limit_name})", size)
    keys = list(grid)
    out = []
    for i, combo in enumerate(itertools.product(*(grid[k] for k in keys))):
        point = {**base, **dict(zip(keys, combo))}
        config, origin = dict(point), {}
        for case in cases:
            if applies(case.only, point):
                _lay_over(config, origin, case)
        try:
            out.append(validate_train_config(config))
        except InvalidInput as exc:
            errors = [{**e, "loc": [*origin[_origin_key(e["loc"])], *e["loc"]]} if _origin_key(e["loc"]) in origin else e
                      for e in exc.errors]
            raise InvalidInput(f"grid run {i} ({dict(zip(keys, combo))}): {exc}", errors) from None
    return out


def _lay_over(config: dict[str, Any], origin: dict[tuple, tuple], case: Case) -> None:
    """A case's options over a run's (``jobs.config.lay_over``: ``overrides`` merge key by key), in place;
    ``origin`` records which case gave which key."""
    merged = lay_over(config, case.options)
    for key, value in case.options.items():
        if not (key == "overrides" and isinstance(value, dict) and isinstance(config.get(key), dict)):
            origin[(key,)] = case.loc  # replaced whole (a merged one keeps where its other keys came from)
        if key == "overrides" and isinstance(value, dict):
            origin.update({("overrides", k): case.loc for k in value})
    config.update(merged)


def _origin_key(loc: list) -> tuple:
    """The key of ``origin`` an error at ``loc`` is located by: an override's own key, else the option."""
    return tuple(loc[:2]) if loc[:1] == ["overrides"] and len(loc) > 1 else tuple(loc[:1])
