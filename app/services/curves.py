"""The curve maths of the API, pure: CSV chunks, and the mean and standard deviation over seeds on a common x-axis."""

from __future__ import annotations

import csv
import io
from typing import Iterator, Sequence

import numpy as np


def csv_chunks(header: list[str], rows: Sequence[Sequence], chunk: int = 5000) -> Iterator[str]:
    """``rows`` as CSV text in chunks of ``chunk`` rows (a streaming response's body)."""
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(header)
    for start in range(0, len(rows), chunk):
        writer.writerows(rows[start : start + chunk])
        yield buf.getvalue()
        buf.seek(0)
        buf.truncate()
    yield buf.getvalue()


def mean_std_on_grid(series: Sequence[tuple[np.ndarray, np.ndarray]], points: int) -> dict:
    """Curves of several runs (each ``(x, y)``, x ascending) on one axis from 0 to the furthest x reached:
    ``points`` values of x; per x the mean, standard deviation (population) and count of the runs that have
    reached it (each run's curve linearly interpolated, only inside its own x range). None where no run has."""
    reached = [s for s in series if len(s[0])]
    top = max((float(s[0][-1]) for s in reached), default=0.0)
    grid = np.linspace(0.0, top, points) if top > 0 else np.zeros(0)
    means, stds, counts = [], [], []
    for gx in grid:
        vals = [float(np.interp(gx, x, y)) for x, y in reached if x[0] <= gx <= x[-1]]
        counts.append(len(vals))
        means.append(float(np.mean(vals)) if vals else None)
        stds.append(float(np.std(vals)) if vals else None)
    return {"x": grid.tolist(), "mean": means, "std": stds, "n": counts}


def downsample(x: np.ndarray, ids: np.ndarray, values: np.ndarray, max_points: int) -> list[dict]:
    """A series' points for a chart of ``max_points``, ordered by (x, row id). At most ``max_points``: every
    point as it is. More: ``bucket = floor((x - lo) * max_points / (hi - lo + 1))`` (exact integers); per
    bucket its last x, the value of its last point there (the last stored where several share that x, as on
    the epoch axis), and the bucket's min and max value, so peaks survive."""
    if len(x) == 0:
        return []
    order = np.lexsort((ids, x))
    xs, vs = x[order], values[order]
    if len(xs) <= max_points:
        return [{"x": int(a), "value": float(v), "min": float(v), "max": float(v)} for a, v in zip(xs.tolist(), vs.tolist())]
    lo, hi = int(xs[0]), int(xs[-1])
    buckets = ((xs - lo) * max_points) // (hi - lo + 1)
    starts = np.flatnonzero(np.r_[True, buckets[1:] != buckets[:-1]])  # xs ascending: buckets are runs
    ends = np.r_[starts[1:], len(xs)] - 1
    lows, highs = np.minimum.reduceat(vs, starts), np.maximum.reduceat(vs, starts)
    return [{"x": int(a), "value": float(v), "min": float(m), "max": float(M)}
            for a, v, m, M in zip(xs[ends].tolist(), vs[ends].tolist(), lows.tolist(), highs.tolist())]

