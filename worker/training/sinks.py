"""Where metric points go: small interfaces, so training runs the same from the CLI, a test or a worker."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Protocol


@dataclasses.dataclass(frozen=True)
class MetricPoint:
    """One value of one series. ``env_steps``: env steps so far; ``epoch``: finished training episodes
    (the paper's epoch: one episode, then the gradient steps); ``wall_time_s``: seconds since the run's
    first start (carried across resumes)."""

    name: str
    value: float
    env_steps: int
    epoch: int
    wall_time_s: float

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self))


class MetricSink(Protocol):
    """``write`` takes points as they happen; ``flush`` at the end of training; ``discard_after(env_steps)``
    is called when a run resumes from a checkpoint taken at ``env_steps``: the sink drops later points, which
    the resumed run produces again (at-least-once work, no point stored twice)."""

    def write(self, points: list[MetricPoint]) -> None: ...

    def flush(self) -> None: ...

    def discard_after(self, env_steps: int) -> None: ...


class JsonlFileSink:
    """Appends points to a JSON-lines file, flushed at every write (a crash loses nothing written)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, points: list[MetricPoint]) -> None:
        if not points:
            return
        with open(self.path, "a") as f:
            f.write("".join(p.to_json() + "\n" for p in points))

    def flush(self) -> None:
        pass

    def discard_after(self, env_steps: int) -> None:
        """Drop points newer than ``env_steps`` (a resumed run replays from its checkpoint: no point twice)."""
        if not self.path.exists():
            return
        kept = [line for line in self.path.read_text().splitlines() if json.loads(line)["env_steps"] <= env_steps]
        self.path.write_text("".join(line + "\n" for line in kept))


def read_points(path: Path) -> list[MetricPoint]:
    return [MetricPoint(**json.loads(line)) for line in Path(path).read_text().splitlines() if line]


class ListSink:
    """Keeps points in memory (tests)."""

    def __init__(self) -> None:
        self.points: list[MetricPoint] = []

    def write(self, points: list[MetricPoint]) -> None:
        self.points.extend(points)

    def flush(self) -> None:
        pass

    def discard_after(self, env_steps: int) -> None:
        self.points = [p for p in self.points if p.env_steps <= env_steps]
