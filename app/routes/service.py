"""The service itself: its workers, its health, and the names it takes (``/api/meta``)."""

from typing import get_args

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from app.deps import READ, Svc, small_read
from app.errors import responses
from app.schemas import Health, Meta, WorkerOut
from envs.config import ACTION_SPACES, CARTESIAN_ORIENTATIONS, JOINT_TARGETS
from jobs.vocabulary import (
    CHECKPOINTS, CURRICULA, EVAL_KINDS, INIT_MODELS, GRID_KEYS, MODEL_CHOICES, PRESET_NAMES, RUN_SORT_COLUMNS, STUDY_PANELS, UNFINISHED, X_AXES,
    JobStatusName,
)
from jobs.config import TrainConfig, load_preset
from jobs.study import definitions

router = APIRouter(prefix="/api", tags=["service"])


@router.get("/workers", response_model=list[WorkerOut], dependencies=READ, responses=responses(401))
def workers(svc: Svc):
    return svc.workers.list()


@router.get("/health", response_model=Health, responses={503: {"model": Health, "description": "the database is unreachable"}})
async def health(svc: Svc):
    h = await small_read(svc, svc.workers.health)
    return JSONResponse(h, status_code=200 if h["status"] == "ok" else 503)


@router.get("/meta", response_model=Meta, responses=responses())
async def meta():
    return Meta(action_spaces=list(ACTION_SPACES), presets=list(PRESET_NAMES), statuses=list(get_args(JobStatusName)),
                unfinished_statuses=[s for s in get_args(JobStatusName) if s in UNFINISHED],
                evaluation_kinds=list(EVAL_KINDS), model_choices=list(MODEL_CHOICES), checkpoints=list(CHECKPOINTS),
                x_axes=list(X_AXES), run_sort_columns=list(RUN_SORT_COLUMNS), grid_keys=list(GRID_KEYS),
                cartesian_orientations=list(CARTESIAN_ORIENTATIONS), joint_targets=list(JOINT_TARGETS), curricula=list(CURRICULA), init_models=list(INIT_MODELS),
                studies=definitions(), study_panels=list(STUDY_PANELS), run_defaults=run_defaults(),
                preset_run_options={p: {a: load_preset(p).run_options(a) for a in ACTION_SPACES} for p in PRESET_NAMES})


def run_defaults() -> dict:
    """Every ``TrainConfig`` field's default, as JSON (declared once, in ``jobs.config``)."""
    return {name: (f.default.model_dump(mode="json", exclude_none=True) if hasattr(f.default, "model_dump") else f.default)
            for name, f in TrainConfig.model_fields.items() if not f.is_required()}
