"""Study definitions (``studies/<name>.toml``): a training grid, the evaluations queued on every run of it when
the run succeeds, and how the report judges the paper's claims (docs/STUDIES.md).

A definition, or the overrides a request applies to it, with an unknown key, a wrong type or a value out of
range is a ``StudyError`` naming the field (its ``loc`` is relative to the definition), the value and what is
allowed. Nothing here imports torch or SB3 (the API process uses it).
"""

from __future__ import annotations

import copy
import dataclasses
import tomllib
from functools import lru_cache
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from jobs.config import TrainConfig
from jobs.validation import InvalidInput
from jobs.evaluation import EvaluationConfig
from jobs.grid import Case, GridError, applies, expand_grid
from jobs.oracle_steps import cap_note
from jobs.seeds import reserved
from jobs.vocabulary import DEFAULT_MAX_ATTEMPTS, STUDY_NAMES, GridKey, ModelChoice, PresetName, StudyEvaluation

STUDY_DIR = Path(__file__).with_name("studies")
MAX_STUDY_EPISODES = 200_000  # evaluation episodes of one study (the paper's: 24 runs x ~350)

# The evaluation kind behind each panel fed by evaluations.
PANEL_KIND = {"disturbance": "disturbance_recovery", "peg_offset": "peg_offset", "transfer": "transfer"}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


STUDY_EVAL_SEED = 3_000_000  # past every run's own evaluation and demonstration starts for run seeds < 1000 (jobs.seeds)
CAPPED_STUDIES = ("paper", "paper-reduced")  # definitions whose episode caps must fit the oracle (jobs.oracle_steps)


class StudyEvaluationSpec(_Strict):
    """One evaluation queued on every run it applies to, when the run succeeds (``EvaluationConfig``'s fields,
    the kind given by the panel)."""

    settings: list[float] = Field(default_factory=list, max_length=64)
    episodes: int = Field(ge=1, le=1000)
    cycles: int = Field(default=1, ge=1, le=100)
    seed: int = Field(default=STUDY_EVAL_SEED, ge=0, le=2**31 - 1,
                      description="episode i starts from seed + i; outside the runs' own evaluation and demonstration starts")
    record: int = Field(default=0, ge=0, le=1000)
    model: ModelChoice = "best"
    only: dict[GridKey, list[Any]] = Field(
        default_factory=dict, description="the run options it applies to (e.g. clearance_mm = [2.0]); empty: every run"
    )


class ReportSettings(_Strict):
    converged: float = Field(default=0.9, gt=0.0, le=1.0, description="a run converged: its last converge_k evaluations at least this")
    converge_k: int = Field(default=3, ge=1, le=100, description="how many of a run's last evaluations must reach converged")
    budget_env_steps: int = Field(
        default=4_000_000, ge=1, le=10**10,
        description="the claims' training budget: a run that neither converged nor trained this long cannot refute a "
                    "claim (the paper's runs converged between 10000 and 14000 epochs of 400 steps: 4M env steps and more)",
    )
    recovered: float = Field(default=0.5, gt=0.0, le=1.0,
                             description="an action space recovers: this share of the disturbed episodes whose undisturbed start inserted insert too")
    disturbance_bins_mm: list[float] = Field(
        default_factory=lambda: [0.0, 10.0, 20.0, 40.0, 80.0, 160.0], min_length=2, max_length=32,
        description="edges of the end-effector offset bins, mm, ascending; offsets past the last edge fall in an open last bin",
    )

    @model_validator(mode="after")
    def _ascending(self):
        edges = self.disturbance_bins_mm
        if any(b <= a for a, b in zip(edges, edges[1:])) or edges[0] < 0:
            raise ValueError(f"disturbance_bins_mm must ascend strictly from >= 0 (got {edges})")
        return self


class RunCase(_Strict):
    """Options for some of the grid's runs (``[[run_for]]``): the runs whose options match ``only`` get
    ``set`` over ``run`` (e.g. a recipe that differs by action space)."""

    only: dict[GridKey, list[Any]] = Field(min_length=1, description="the run options it applies to (grid or run keys), e.g. action_space = [\"joint_position\"]")
    set: dict[str, Any] = Field(min_length=1, description="training-config fields those runs get instead of run's")


class StudySpec(_Strict):
    name: str
    description: str
    preset: PresetName
    run: dict[str, Any] = Field(default_factory=dict, description="options every run shares (TrainConfig fields)")
    run_for: list[RunCase] = Field(default_factory=list, max_length=64,
                                   description="options for the runs that match (in order; a later one wins a key)")
    grid: dict[GridKey, list[Any]]
    evaluations: dict[StudyEvaluation, StudyEvaluationSpec] = Field(default_factory=dict)
    report: ReportSettings = ReportSettings()
    max_attempts: int = Field(default=DEFAULT_MAX_ATTEMPTS, ge=1, le=100)


class StudyError(InvalidInput):
    """A definition or overrides that cannot make a study (``loc`` relative to the definition: ``grid.seed``,
    ``evaluations.peg_offset.episodes``, ...)."""


@dataclasses.dataclass(frozen=True)
class PlannedEvaluation:
    panel: str
    config: dict[str, Any]  # an EvaluationConfig's JSON without run_id
    only: dict[str, list[Any]]
    episodes: int  # per run

    def applies_to(self, run_config: dict[str, Any]) -> bool:
        return applies(self.only, run_config)


@dataclasses.dataclass(frozen=True)
class StudyPlan:
    spec: StudySpec
    runs: list[TrainConfig]
    evaluations: list[PlannedEvaluation]

    @property
    def evaluation_episodes(self) -> int:
        return sum(e.episodes for r in self.runs for e in self.evaluations if e.applies_to(r.model_dump(mode="json")))

    @property
    def evaluation_jobs(self) -> int:
        return sum(1 for r in self.runs for e in self.evaluations if e.applies_to(r.model_dump(mode="json")))


def _error(loc: list, msg: str, value: Any) -> StudyError:
    where = ".".join(map(str, loc)) or "study"
    return StudyError(f"invalid study: {where}: {msg} (got {value!r})", [{"loc": loc, "msg": msg, "input": value}])


@lru_cache(maxsize=None)
def definition_data(name: str) -> dict[str, Any]:
    """The raw data of a built-in definition (``studies/<name>.toml``)."""
    if name not in STUDY_NAMES:
        raise _error(["study"], f"must be one of {list(STUDY_NAMES)}", name)
    with open(STUDY_DIR / f"{name}.toml", "rb") as f:
        return {"name": name, **tomllib.load(f)}


def merge(data: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """``overrides`` applied to a definition's data: tables merge key by key, any other value replaces,
    ``None`` removes the key (e.g. ``{"evaluations": {"transfer": None}}`` drops that evaluation)."""
    out = copy.deepcopy(data)
    for key, value in overrides.items():
        if value is None:
            out.pop(key, None)
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def plan(name: str, overrides: dict[str, Any] | None = None, *, max_runs: int) -> StudyPlan:
    """A built-in definition with ``overrides``, validated whole: the spec, every run's config and every
    evaluation's config (checked as an ``EvaluationConfig``). ``StudyError`` names what is wrong."""
    data = definition_data(name)
    if overrides:
        if "name" in overrides:
            raise _error(["name"], "the definition's name cannot be overridden (POST another study instead)", overrides["name"])
        data = merge(data, overrides)
    return plan_from_data(data, max_runs=max_runs)


def plan_from_data(data: dict[str, Any], *, max_runs: int) -> StudyPlan:
    try:
        spec = StudySpec.model_validate(data)
    except ValidationError as exc:
        errors = [{"loc": list(e["loc"]), "msg": e["msg"], "input": e.get("input")} for e in exc.errors(include_url=False)]
        lines = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']} (got {e['input']!r})" for e in errors)
        raise StudyError(f"invalid study: {lines}", errors) from None
    if "preset" in spec.run:
        raise _error(["run", "preset"], "give the preset as the study's own 'preset'", spec.run["preset"])
    cases = []
    for i, c in enumerate(spec.run_for):
        _check_only(spec, c.only, ["run_for", i, "only"])
        for key, value in c.set.items():  # an unknown field: the run's validation, located here by expand_grid
            if key == "preset" or key in spec.grid:
                what = "the study's own 'preset'" if key == "preset" else "the grid"
                raise _error(["run_for", i, "set", key], f"is given by {what}: a run_for table may not change it", value)
        cases.append(Case(only=dict(c.only), options=dict(c.set), loc=("run_for", i, "set")))
    try:
        runs = expand_grid({"preset": spec.preset, **spec.run}, spec.grid, max_runs, limit_name="DUALARM_MAX_SWEEP_RUNS",
                           cases=cases)
    except GridError as exc:
        raise _error(["grid", *exc.errors[0]["loc"]], str(exc), exc.errors[0]["input"]) from None
    except InvalidInput as exc:
        errors = [e if e["loc"][:1] == ["run_for"] else {**e, "loc": ["run", *e["loc"]]} for e in exc.errors]
        raise StudyError(f"invalid study: {exc}", errors) from None
    if spec.name in CAPPED_STUDIES:
        _check_caps(spec, runs)
    _check_fresh_starts(spec, runs)
    evaluations = []
    for panel, ev in spec.evaluations.items():
        _check_only(spec, ev.only, ["evaluations", panel, "only"])
        fields = ev.model_dump(exclude={"only"})
        try:
            config = EvaluationConfig.model_validate({"run_id": 1, "kind": PANEL_KIND[panel], **fields})
        except ValidationError as exc:
            e = exc.errors(include_url=False)[0]
            raise _error(["evaluations", panel, *e["loc"]], e["msg"], e.get("input")) from None
        body = config.model_dump(mode="json")
        del body["run_id"]
        evaluations.append(PlannedEvaluation(panel=panel, config=body, only=dict(ev.only), episodes=config.total_episodes))
    out = StudyPlan(spec=spec, runs=runs, evaluations=evaluations)
    if out.evaluation_episodes > MAX_STUDY_EPISODES:
        raise _error(["evaluations"], f"the study's evaluations make {out.evaluation_episodes} episodes; at most {MAX_STUDY_EPISODES} are allowed",
                     out.evaluation_episodes)
    return out


def _check_only(spec: StudySpec, only: dict[str, list[Any]], loc: list) -> None:
    """An ``only`` (an evaluation's, a run_for table's) matches run options the study gives: grid or run keys."""
    for key in only:
        if key not in spec.grid and key not in spec.run:
            raise _error([*loc, key], "must be a key of the grid or of run", key)


def _check_fresh_starts(spec: StudySpec, runs: list[TrainConfig]) -> None:
    """A study's evaluations judge on starts of their own: none of a run's training-time evaluation starts (which
    chose its best model) or demonstration starts (``jobs.seeds``)."""
    for panel, ev in spec.evaluations.items():
        first, last = ev.seed, ev.seed + ev.episodes * ev.cycles - 1
        for config in runs:
            for lo, hi in reserved(config.seed):
                if first < hi and last >= lo:
                    raise _error(["evaluations", panel, "seed"],
                                 f"episodes {first}..{last} overlap starts {lo}..{hi - 1} that run seed {config.seed} uses for its "
                                 f"training-time evaluations or demonstrations (the ones that chose its best model); pick a seed "
                                 f"outside them (default {STUDY_EVAL_SEED})", ev.seed)


def _check_caps(spec: StudySpec, runs: list[TrainConfig]) -> None:
    """The paper's studies compare success rates: refuse episodes shorter than the oracle needs to insert there
    (measured, ``jobs.oracle_steps``), in training and in the transfer evaluation (the real_safe profile)."""
    transfer = spec.evaluations.get("transfer")
    for config in runs:
        cap = config.resolved_preset().env.max_episode_steps
        profiles = ["sim"] + (["real_safe"] if transfer is not None and applies(transfer.only, config.model_dump(mode="json")) else [])
        for profile in profiles:
            note = cap_note(profile, config.action_space, config.clearance_mm, cap)
            if note is not None:
                raise _error(["preset"], f"episodes too short for the {spec.name} study: {note}; use a preset with "
                                         f"longer episodes (e.g. demos or paper: 400 steps)", spec.preset)


@lru_cache(maxsize=1)
def definitions() -> list[dict[str, Any]]:
    """Every built-in definition's name, description and sizes (``GET /api/meta``)."""
    out = []
    for name in STUDY_NAMES:
        p = plan(name, max_runs=10**6)
        out.append({"name": name, "description": p.spec.description, "preset": p.spec.preset, "runs": len(p.runs),
                    "evaluation_jobs": p.evaluation_jobs, "evaluation_episodes": p.evaluation_episodes})
    return out
