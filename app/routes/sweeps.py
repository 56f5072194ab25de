"""``/api/sweeps``: grids of training runs."""

from typing import Annotated

from fastapi import APIRouter, Query

from app.deps import READ, WRITE, IdempotencyKey, JobId, Svc
from app.errors import responses
from app.schemas import SweepCreate, SweepOut
from jobs.vocabulary import XAxis

router = APIRouter(prefix="/api/sweeps", tags=["sweeps"])


@router.post("", status_code=201, response_model=SweepOut, dependencies=WRITE, responses=responses(401))
def create_sweep(body: SweepCreate, svc: Svc, key: IdempotencyKey = None):
    def create(claim):
        return svc.sweeps.create(body.base, body.grid, name=body.name, priority=body.priority,
                                 max_attempts=body.max_attempts, idempotency=claim).model_dump(mode="json")

    return svc.idempotent("sweeps", key, body.model_dump(mode="json"), create=create,
                          replay=lambda sweep_id: svc.sweeps.get(sweep_id).model_dump(mode="json"))


@router.get("/{sweep_id}", response_model=SweepOut, dependencies=READ, responses=responses(401, 404))
def get_sweep(sweep_id: JobId, svc: Svc):
    return svc.sweeps.get(sweep_id)


@router.get("/{sweep_id}/curves", dependencies=READ, responses=responses(401, 404))
def sweep_curves(
    sweep_id: JobId, svc: Svc,
    name: Annotated[str, Query(min_length=1, max_length=64)] = "eval/success_rate",
    x: Annotated[XAxis, Query()] = "env_steps",
    points: Annotated[int, Query(ge=2, le=2000)] = 200,
):
    return svc.sweeps.curves(sweep_id, name, x=x, points=points)
