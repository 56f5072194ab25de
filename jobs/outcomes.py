"""What a job process reports to its worker when it ends (sent through a pipe: plain frozen records)."""

from __future__ import annotations

import dataclasses
from typing import Any


@dataclasses.dataclass(frozen=True)
class Succeeded:
    """The job did all its work; ``result`` is stored on the job."""

    result: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class Stopped:
    """The job stopped when asked (a cancel or a worker's warm stop), with its work so far saved."""

    result: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class Failed:
    """The job raised: ``error`` (its last line first), and whether another attempt could succeed."""

    error: str
    retryable: bool


Outcome = Succeeded | Stopped | Failed
