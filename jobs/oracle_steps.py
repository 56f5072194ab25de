"""How many policy steps the scripted oracle needs to insert, as measured: a learned policy cannot be judged
on episodes shorter than the task takes (docs/BENCHMARKS.md, "Scripted oracle").

The largest number of steps the oracle (``envs.oracle.InsertionOracle``, absolute joint targets) took over the
seeds it was measured on, per controller profile, action space and clearance: ``scripts/oracle_stats.py``
(10 seeds for ``sim``; ``--seeds 5 --clearances 2 --profile real_safe``), 2026-12-15, python-svc. Data, not a
bound: a policy may need more than the oracle, never less is assumed.
"""

from __future__ import annotations

MEASURED = "scripts/oracle_stats.py, 2026-12-15 (docs/BENCHMARKS.md: 'Scripted oracle')"
ORACLE_MAX_STEPS: dict[tuple[str, str, float], int] = {
    ("sim", "joint_position", 2.0): 233,
    ("sim", "joint_position", 0.5): 341,
    ("sim", "cartesian_impedance", 2.0): 152,
    ("sim", "cartesian_impedance", 0.5): 165,
    ("sim", "variable_impedance", 2.0): 159,
    ("sim", "variable_impedance", 0.5): 172,
    ("real_safe", "joint_position", 2.0): 250,
    ("real_safe", "cartesian_impedance", 2.0): 230,
    ("real_safe", "variable_impedance", 2.0): 240,
}


def oracle_needs(profile: str, action_space: str, clearance_mm: float) -> int | None:
    """The oracle's measured largest insertion time (steps) there, or None where it was not measured."""
    return ORACLE_MAX_STEPS.get((profile, action_space, float(clearance_mm)))


def cap_note(profile: str, action_space: str, clearance_mm: float, cap: int) -> str | None:
    """A sentence where an episode cap is shorter than the oracle needs there, else None."""
    need = oracle_needs(profile, action_space, clearance_mm)
    if need is None or cap >= need:
        return None
    return (f"success is capped: {action_space} at {clearance_mm:g} mm ({profile}) needs up to {need} steps (the oracle, "
            f"{MEASURED}); these episodes end at {cap}")
