"""A grid of training runs: every combination of some run options over a base config, each validated.

Sweeps (``POST /api/sweeps``) and studies (``jobs.study``) both expand their grids here.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

from jobs.config import TrainConfig
from jobs.validation import InvalidInput, validate_train_config
from jobs.vocabulary import GRID_KEYS


class GridError(InvalidInput):
    """A grid that cannot be expanded: ``loc`` names the key (relative to the grid)."""

    def __init__(self, loc: list, message: str, value: Any) -> None:
        super().__init__(message, [{"loc": list(loc), "msg": message, "input": value}])


def grid_size(grid: dict[str, list]) -> int:
    return math.prod(len(v) for v in grid.values())  # exact integers: numpy's int64 product can wrap


def expand_grid(base: dict[str, Any], grid: dict[str, list], max_runs: int, *, limit_name: str) -> list[TrainConfig]:
    """Every combination of ``grid`` over ``base``, each validated (all or nothing). ``GridError`` for an
    unknown key, an empty list, a key in both, or more than ``max_runs`` runs (``limit_name``: the setting
    that sets it, for the message); ``InvalidInput`` naming the combination for an invalid run."""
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
        config = {**base, **dict(zip(keys, combo))}
        try:
            out.append(validate_train_config(config))
        except InvalidInput as exc:
            raise InvalidInput(f"grid run {i} ({dict(zip(keys, combo))}): {exc}", exc.errors) from None
    return out
