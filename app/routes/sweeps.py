"""``/api/sweeps``: grids of training runs."""

from typing import Annotated

from fastapi import APIRouter, Query

from app.deps import READ, WRITE, Create, JobId, Svc
from app.errors import responses
from app.schemas import SweepCreate, SweepOut
from jobs.vocabulary import SUCCESS_METRIC, XAxis

router = APIRouter(prefix="/api/sweeps", tags=["sweeps"])


@router.post("", status_code=201, response_model=SweepOut, dependencies=WRITE, responses=responses(401))
def create_sweep(body: SweepCreate, svc: Svc, create: Create):
    return create("sweeps", svc.sweeps, body)


@router.get("/{sweep_id}", response_model=SweepOut, dependencies=READ, responses=responses(401, 404))
def get_sweep(sweep_id: JobId, svc: Svc):
    return svc.sweeps.get(sweep_id)


@router.get("/{sweep_id}/curves", dependencies=READ, responses=responses(401, 404))
def sweep_curves(
    sweep_id: JobId, svc: Svc,
    name: Annotated[str, Query(min_length=1, max_length=64,
                               description="the series; default the evaluations' physical success, the service's success")] = SUCCESS_METRIC,
    x: Annotated[XAxis, Query()] = "env_steps",
    points: Annotated[int, Query(ge=2, le=2000)] = 200,
):
    return svc.sweeps.curves(sweep_id, name, x=x, points=points)
