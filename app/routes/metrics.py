"""``/api/runs/{id}/metric-names`` and ``/api/runs/{id}/metrics``: a run's series."""

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from app.deps import READ, Flights, JobId, Svc, small_read
from app.errors import responses
from app.schemas import MetricName, MetricSeries

from jobs.vocabulary import XAxis
from jobs.validation import InvalidInput

router = APIRouter(prefix="/api/runs/{run_id}", tags=["metrics"])


@router.get("/metric-names", response_model=list[MetricName], dependencies=READ, responses=responses(401, 404))
def metric_names(run_id: JobId, svc: Svc):
    return svc.metrics.names(run_id)


@router.get("/metrics", response_model=MetricSeries, dependencies=READ, responses={
    200: {"content": {"text/csv": {}}, "description": "JSON series, or CSV with format=csv"}, **responses(401, 404)})
async def metrics(
    run_id: JobId, svc: Svc, flights: Flights,
    name: Annotated[str | None, Query(min_length=1, max_length=64, description="e.g. eval/success_rate or success_rate")] = None,
    max_points: Annotated[int, Query(ge=2, le=10_000)] = 500,
    x: Annotated[XAxis, Query()] = "env_steps",
    format: Annotated[Literal["json", "csv"], Query()] = "json",
):
    if format == "csv":
        chunks = await run_in_threadpool(svc.metrics.csv, run_id, name)
        return StreamingResponse(chunks, media_type="text/csv",
                                 headers={"Content-Disposition": f'attachment; filename="run{run_id}_metrics.csv"'})
    if not name:
        raise InvalidInput.one(["query", "name"], "name is required for the JSON series (see /api/runs/{id}/metric-names)")
    body, key = await small_read(svc, svc.metrics.cached_series, run_id, name, max_points=max_points, x=x)
    if body is None:
        body = await flights.run(key, svc.metrics.series_json, run_id, name, max_points=max_points, x=x)
    return Response(body, media_type="application/json")
