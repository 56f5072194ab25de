"""``/api/runs``: training runs."""

from typing import Annotated

from fastapi import APIRouter, Query, Response
from fastapi.responses import FileResponse

from app.deps import READ, WRITE, Create, Flights, JobId, Svc, small_read
from app.errors import responses
from app.schemas import Page, RunConfigOut, RunCreate, RunOut
from envs.config import CLEARANCE_MM_MAX, ActionSpace
from jobs.vocabulary import Checkpoint, JobStatusName, PresetName, RunSort

router = APIRouter(prefix="/api/runs", tags=["runs"])


@router.post("", status_code=201, response_model=RunOut, dependencies=WRITE, responses=responses(401))
def create_run(body: RunCreate, svc: Svc, create: Create):
    return create("runs", svc.runs, body)


@router.get("", response_model=Page[RunOut], dependencies=READ, responses=responses(401))
async def list_runs(
    svc: Svc,
    flights: Flights,
    status: Annotated[list[JobStatusName] | None, Query()] = None,
    action_space: Annotated[list[ActionSpace] | None, Query()] = None,
    clearance_mm: Annotated[list[Annotated[float, Query(gt=0, le=CLEARANCE_MM_MAX)]] | None, Query()] = None,
    preset: Annotated[list[PresetName] | None, Query()] = None,
    sweep: Annotated[int | None, Query(ge=1, le=2**62)] = None,
    sort: Annotated[RunSort, Query(description="a column, '-' prefix for descending")] = "-id",
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
):
    query = dict(status=status, action_space=action_space, clearance_mm=clearance_mm, preset=preset,
                 sweep_id=sweep, sort=sort, limit=limit, offset=offset)
    # A cache check, then, on a miss, one computation in the thread pool shared by every request that misses
    # on the same (query, revision).
    body, key = await small_read(svc, svc.runs.cached_page, **query)
    if body is None:
        body = await flights.run(key, svc.runs.page, **query)
    return Response(body, media_type="application/json")  # built from validated RunOut items: no second pass


@router.get("/{run_id}", response_model=RunOut, dependencies=READ, responses=responses(401, 404))
def get_run(run_id: JobId, svc: Svc):
    return svc.runs.out(run_id)


@router.get("/{run_id}/config", response_model=RunConfigOut, dependencies=READ, responses=responses(401, 404))
def run_config(run_id: JobId, svc: Svc):
    """The run's options and the preset's values in effect, with what differs from the defaults marked."""
    return svc.runs.config(run_id)


@router.post("/{run_id}/cancel", status_code=202, response_model=RunOut, dependencies=WRITE, responses=responses(401, 404, 409))
def cancel_run(run_id: JobId, svc: Svc):
    return svc.runs.cancel(run_id)


@router.delete("/{run_id}", status_code=204, dependencies=WRITE, responses=responses(401, 404, 409))
def delete_run(run_id: JobId, svc: Svc):
    svc.runs.delete(run_id)
    return Response(status_code=204)


@router.get("/{run_id}/model", dependencies=READ, responses={
    200: {"content": {"application/zip": {}}, "description": "an SB3 zip (SAC.load)"}, **responses(401, 404)})
def model(run_id: JobId, svc: Svc, checkpoint: Annotated[Checkpoint | None, Query(
        description="default: the final model, else the latest checkpoint")] = None):
    key = svc.runs.model_file(run_id, checkpoint)
    return FileResponse(svc.store.local_path(key), media_type="application/zip", filename=f"run{run_id}_{checkpoint or 'model'}.zip")
