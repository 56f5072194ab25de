"""Where a run's episodes start (env seeds), stated once: training-time evaluations (which choose the best model)
and demonstrations each draw from a block of their own per run seed, so no start is used for two purposes,
and a study's evaluations can be checked to start elsewhere (``jobs.study``)."""

from __future__ import annotations

SEED_STRIDE = 1000  # starts per run seed in each block
EVAL_SEED_OFFSET = 1_000_000  # training-time evaluation i of run seed s: EVAL_SEED_OFFSET + SEED_STRIDE * s + i
DEMO_SEED_OFFSET = 2_000_000  # demonstration i of run seed s: DEMO_SEED_OFFSET + SEED_STRIDE * s + i


def reserved(run_seed: int) -> list[tuple[int, int]]:
    """The starts ``[lo, hi)`` a run of this seed uses for its evaluations and its demonstrations."""
    return [(base + SEED_STRIDE * run_seed, base + SEED_STRIDE * (run_seed + 1)) for base in (EVAL_SEED_OFFSET, DEMO_SEED_OFFSET)]
