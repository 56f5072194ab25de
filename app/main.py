"""The FastAPI app: thin routes over ``app.services``. Never imports torch or SB3.

(No ``from __future__ import annotations`` here: FastAPI reads the routes' annotations at definition time,
and some of them are local to ``create_app``.)

``create_app(settings)`` builds it; the lifespan applies migrations and opens the database.
"""


import contextlib
import functools
import hmac
from pathlib import Path
from typing import Annotated, Literal

import anyio.to_thread
from fastapi import Depends, FastAPI, Header, HTTPException, Path as PathParam, Query, Request, Response
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse, StreamingResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy.exc import OperationalError
from starlette.concurrency import run_in_threadpool

from app.flights import SingleFlight
from app.schemas import (
    EpisodeOut, EvaluationCreate, EvaluationEpisodeOut, EvaluationOut, Health, MetricName, MetricSeries, Page,
    RunCreate, RunOut, SweepCreate, SweepOut, WorkerOut,
)
from app.services import BadRequest, Conflict, NotFound, Services, X_AXES, run_out
from app.settings import Settings
from replay.client_page import viser_client_html
from envs.recording import EpisodeRecording
from storage.artifacts import LocalArtifactStore
from storage.db import Database
from storage.models import Job
from jobs.enqueue import InvalidJobConfig

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"
JobId = Annotated[int, PathParam(ge=1, le=2**62)]
# The same key with the same request creates nothing the second time and returns the first response
# (storage/idempotency.py); kept 24 h.
IdempotencyKeyHeader = Annotated[str | None, Header(
    alias="Idempotency-Key", min_length=1, max_length=255,
    description="any unique string per intended create (a UUID): a retry with the same key and request returns the "
                "first response and creates nothing; the same key with another request is a 422; keys are kept 24 h",
)]
STATUSES = Literal["queued", "running", "succeeded", "failed", "cancelled"]
ACTION_SPACES = Literal["joint_position", "cartesian_impedance", "variable_impedance"]
PRESETS = Literal["paper", "fast", "smoke"]


def evaluation_out(job: Job, episodes=None) -> EvaluationOut:
    return EvaluationOut(
        id=job.id, run_id=job.run_id, status=job.status, config=job.config, attempts=job.attempts,
        max_attempts=job.max_attempts, error=job.error, episodes_done=job.timesteps_done,
        episodes_total=job.total_timesteps, progress=job.progress,
        summary=(job.result or {}).get("settings"), created_at=job.created_at, started_at=job.started_at,
        finished_at=job.finished_at,
        episodes=[EvaluationEpisodeOut.model_validate(e) for e in episodes] if episodes is not None else None,
    )


def episode_out(ep, trajectory=None) -> EpisodeOut:
    return EpisodeOut(
        id=ep.id, evaluation_id=ep.job_id, run_id=ep.run_id, setting=ep.setting, episode=ep.episode, n_steps=ep.n_steps,
        success=ep.success, meta=ep.meta, created_at=ep.created_at, replay_url=f"/replay/{ep.id}", trajectory=trajectory,
    )


def app_from_env() -> FastAPI:
    """The app from the DUALARM_* environment (uvicorn's factory in each of several API processes)."""
    from app.settings import get_settings

    return create_app(get_settings())


def create_app(settings: Settings) -> FastAPI:
    state: dict = {}

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        # Handlers run in anyio's thread pool with one pooled database connection per thread (no request opens
        # and closes one of its own under load), plus a few for the event loop's small reads.
        anyio.to_thread.current_default_thread_limiter().total_tokens = settings.api_threads
        db = Database(settings.resolved_database_url, pool_size=settings.api_threads, max_overflow=4)  # migrates
        state["services"] = app.state.services = Services(
            db, LocalArtifactStore(settings.resolved_artifacts_dir),
            max_sweep_runs=settings.max_sweep_runs, worker_alive_s=max(settings.lease_s, 3 * settings.heartbeat_s),
        )
        try:
            yield
        finally:
            db.dispose()

    app = FastAPI(
        title="dualarm", version="0.1.0", lifespan=lifespan,
        description="Dual-arm peg-in-hole with SAC + HER: training runs, evaluations, sweeps, curves, models, episodes.",
    )

    app.state.settings = settings
    flights = SingleFlight()

    async def small_read(fn, *args, **kwargs):
        """One small read (a cache check, health): in the event loop where the database's reads are local
        (SQLite), in the thread pool elsewhere, where a database that is slow or down must not stall every
        request of the process."""
        if state["services"].db.local_reads:
            return fn(*args, **kwargs)
        return await run_in_threadpool(functools.partial(fn, *args, **kwargs))

    # Dependencies are ``async def``: a plain ``def`` one would cost each request a trip through the thread pool.
    async def services() -> Services:
        return state["services"]

    def _token_ok(request: Request) -> bool:
        header = request.headers.get("authorization", "")
        scheme, _, token = header.partition(" ")
        return scheme.lower() == "bearer" and hmac.compare_digest(token.encode(), settings.api_token.encode())

    async def require_write(request: Request) -> None:
        if settings.api_token and not _token_ok(request):
            raise HTTPException(401, "this server needs 'Authorization: Bearer <token>' for writes (DUALARM_API_TOKEN)",
                                headers={"WWW-Authenticate": "Bearer"})

    async def require_read(request: Request) -> None:
        if settings.api_token and settings.read_requires_token and not _token_ok(request):
            raise HTTPException(401, "this server needs 'Authorization: Bearer <token>' for reads (DUALARM_READ_REQUIRES_TOKEN)",
                                headers={"WWW-Authenticate": "Bearer"})

    Svc = Annotated[Services, Depends(services)]
    write = [Depends(require_write)]
    read = [Depends(require_read)]

    @app.exception_handler(NotFound)
    async def _not_found(request, exc):
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(Conflict)
    async def _conflict(request, exc):
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.exception_handler(BadRequest)
    async def _bad_request(request, exc):
        return JSONResponse({"detail": [{"loc": exc.loc, "msg": exc.msg, "input": exc.value}]}, status_code=422)

    @app.exception_handler(OperationalError)
    async def _database_unavailable(request, exc):
        # The database is away, locked past its timeout, or refusing connections: retry later.
        reason = str(exc.orig if exc.orig is not None else exc).strip().splitlines()[0][:300]
        return JSONResponse({"detail": f"the database is unavailable ({type(exc.orig or exc).__name__}: {reason}); try again later"},
                            status_code=503, headers={"Retry-After": "5"})

    @app.exception_handler(InvalidJobConfig)
    async def _invalid_config(request, exc):
        detail = [{"loc": ["body", *e["loc"]], "msg": e["msg"], "input": e["input"]} for e in exc.errors]
        return JSONResponse({"detail": detail, "message": str(exc)}, status_code=422)

    # --- runs ------------------------------------------------------------------------------------

    @app.post("/api/runs", status_code=201, response_model=RunOut, dependencies=write, tags=["runs"])
    def create_run(body: RunCreate, svc: Svc, key: IdempotencyKeyHeader = None):
        return svc.idempotent(
            "runs", key, body.model_dump(mode="json"),
            create=lambda claim: run_out(svc.create_run(body.train_config(), priority=body.priority, max_attempts=body.max_attempts,
                                                        idempotency=claim)).model_dump(mode="json"),
            replay=lambda run_id: run_out(svc.get_job(run_id, "train")).model_dump(mode="json"),
        )

    @app.get("/api/runs", response_model=Page[RunOut], dependencies=read, tags=["runs"])
    async def list_runs(
        svc: Svc,
        status: Annotated[list[STATUSES] | None, Query()] = None,
        action_space: Annotated[list[ACTION_SPACES] | None, Query()] = None,
        clearance_mm: Annotated[list[Annotated[float, Query(gt=0, le=10)]] | None, Query()] = None,
        preset: Annotated[list[PRESETS] | None, Query()] = None,
        sweep: Annotated[int | None, Query(ge=1, le=2**62)] = None,
        sort: Annotated[str, Query(max_length=40, description="a column, '-' prefix for descending")] = "-id",
        limit: Annotated[int, Query(ge=1, le=500)] = 50,
        offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
    ):
        query = dict(status=status, action_space=action_space, clearance_mm=clearance_mm, preset=preset,
                     sweep_id=sweep, sort=sort, limit=limit, offset=offset)
        # A cache check, then, on a miss, one computation in the thread pool shared by every request that
        # misses on the same (query, revision).
        body, key = await small_read(svc.cached_runs_page, **query)
        if body is None:
            body = await flights.run(key, functools.partial(svc.runs_page, **query))
        return Response(body, media_type="application/json")  # built from validated RunOut items: no second pass

    @app.get("/api/runs/{run_id}", response_model=RunOut, dependencies=read, tags=["runs"])
    def get_run(run_id: JobId, svc: Svc):
        return run_out(svc.get_job(run_id, "train"))

    @app.post("/api/runs/{run_id}/cancel", status_code=202, response_model=RunOut, dependencies=write, tags=["runs"])
    def cancel_run(run_id: JobId, svc: Svc):
        return run_out(svc.cancel(run_id, "train"))

    @app.delete("/api/runs/{run_id}", status_code=204, dependencies=write, tags=["runs"])
    def delete_run(run_id: JobId, svc: Svc):
        svc.delete_run(run_id)
        return Response(status_code=204)

    @app.get("/api/runs/{run_id}/metric-names", response_model=list[MetricName], dependencies=read, tags=["metrics"])
    def metric_names(run_id: JobId, svc: Svc):
        return svc.metric_names(run_id)

    @app.get("/api/runs/{run_id}/metrics", response_model=MetricSeries, dependencies=read, tags=["metrics"],
             responses={200: {"content": {"text/csv": {}}, "description": "JSON series, or CSV with format=csv"}})
    async def metrics(
        run_id: JobId, svc: Svc,
        name: Annotated[str | None, Query(min_length=1, max_length=64, description="e.g. eval/success_rate or success_rate")] = None,
        max_points: Annotated[int, Query(ge=2, le=10_000)] = 500,
        x: Annotated[Literal["env_steps", "epoch"], Query()] = "env_steps",
        format: Annotated[Literal["json", "csv"], Query()] = "json",
    ):
        if format == "csv":
            chunks = await run_in_threadpool(svc.metric_csv, run_id, name)
            return StreamingResponse(chunks, media_type="text/csv",
                                     headers={"Content-Disposition": f'attachment; filename="run{run_id}_metrics.csv"'})
        if not name:
            raise BadRequest(["query", "name"], "name is required for the JSON series (see /api/runs/{id}/metric-names)")
        body, key = await small_read(svc.cached_metric_series, run_id, name, max_points=max_points, x=x)  # as in list_runs
        if body is None:
            body = await flights.run(key, functools.partial(svc.metric_series_json, run_id, name, max_points=max_points, x=x))
        return Response(body, media_type="application/json")

    @app.get("/api/runs/{run_id}/model", dependencies=read, tags=["runs"],
             responses={200: {"content": {"application/zip": {}}, "description": "an SB3 zip (SAC.load)"}})
    def model(run_id: JobId, svc: Svc, checkpoint: Annotated[Literal["final", "latest", "best"] | None, Query()] = None):
        if checkpoint is None:  # the final model, else the latest checkpoint
            try:
                key = svc.model_key(run_id, "final")
            except NotFound:
                key = svc.model_key(run_id, "latest")
        else:
            key = svc.model_key(run_id, checkpoint)
        return FileResponse(svc.store.local_path(key), media_type="application/zip", filename=f"run{run_id}_{checkpoint or 'model'}.zip")

    # --- evaluations and episodes ----------------------------------------------------------------

    @app.post("/api/runs/{run_id}/evaluations", status_code=201, response_model=EvaluationOut, dependencies=write, tags=["evaluations"])
    def create_evaluation(run_id: JobId, body: EvaluationCreate, svc: Svc, key: IdempotencyKeyHeader = None):
        if body.run_id is not None and body.run_id != run_id:
            raise BadRequest(["body", "run_id"], f"run_id must match the path's run ({run_id}) or be left out", body.run_id)
        return svc.idempotent(
            "evaluations", key, {"run_id": run_id, "body": body.model_dump(mode="json")},
            create=lambda claim: evaluation_out(svc.create_evaluation(
                run_id, body.evaluation_config(), priority=body.priority, max_attempts=body.max_attempts, idempotency=claim,
            )).model_dump(mode="json"),
            replay=lambda evaluation_id: evaluation_out(svc.get_job(evaluation_id, "evaluate")).model_dump(mode="json"),
        )

    @app.get("/api/runs/{run_id}/evaluations", response_model=list[EvaluationOut], dependencies=read, tags=["evaluations"])
    def list_evaluations(run_id: JobId, svc: Svc):
        return [evaluation_out(j) for j in svc.list_evaluations(run_id)]

    @app.get("/api/evaluations/{evaluation_id}", response_model=EvaluationOut, dependencies=read, tags=["evaluations"])
    def get_evaluation(evaluation_id: JobId, svc: Svc):
        job = svc.get_job(evaluation_id, "evaluate")
        return evaluation_out(job, svc.evaluation_episodes(evaluation_id))

    @app.post("/api/evaluations/{evaluation_id}/cancel", status_code=202, response_model=EvaluationOut, dependencies=write, tags=["evaluations"])
    def cancel_evaluation(evaluation_id: JobId, svc: Svc):
        return evaluation_out(svc.cancel(evaluation_id, "evaluate"))

    @app.get("/api/runs/{run_id}/episodes", response_model=list[EpisodeOut], dependencies=read, tags=["episodes"])
    def list_episodes(run_id: JobId, svc: Svc):
        return [episode_out(e) for e in svc.list_episodes(run_id)]

    @app.get("/api/episodes/{episode_id}", response_model=EpisodeOut, dependencies=read, tags=["episodes"])
    def get_episode(episode_id: JobId, svc: Svc):
        ep, data = svc.get_episode(episode_id)
        recording = EpisodeRecording.from_bytes(data)
        trajectory = recording.to_dict()
        trajectory["goal_distance_mm"] = [round(float(d), 3) for d in recording.goal_distance_mm()]  # per frame, derived
        return episode_out(ep, trajectory)

    @app.get("/api/episodes/{episode_id}/replay.viser", dependencies=read, tags=["episodes"],
             responses={200: {"content": {"application/octet-stream": {}}, "description": "a viser recording"}})
    def episode_viser(episode_id: JobId, svc: Svc):
        return Response(svc.episode_viser(episode_id), media_type="application/octet-stream",
                        headers={"Cache-Control": "private, max-age=3600"})

    @app.get("/replay/{episode_id}", dependencies=read, tags=["episodes"], response_class=HTMLResponse)
    def replay_page(episode_id: JobId, request: Request, svc: Svc):
        """viser's own client playing the episode's recording (no live replay server needed)."""
        svc.get_episode_row(episode_id)  # 404 for an unknown episode
        if "playbackPath" not in request.query_params:
            return RedirectResponse(f"/replay/{episode_id}?playbackPath=/api/episodes/{episode_id}/replay.viser", status_code=307)
        return HTMLResponse(viser_client_html())

    # --- sweeps ----------------------------------------------------------------------------------

    def sweep_out(svc: Services, sweep) -> SweepOut:
        runs, _ = svc.list_runs(sweep_id=sweep.id, sort="id", limit=10_000)
        counts: dict[str, int] = {}
        for r in runs:
            counts[r.status] = counts.get(r.status, 0) + 1
        return SweepOut(id=sweep.id, name=sweep.name, base=sweep.base, grid=sweep.grid, created_at=sweep.created_at,
                        run_ids=[r.id for r in runs], status_counts=counts)

    @app.post("/api/sweeps", status_code=201, response_model=SweepOut, dependencies=write, tags=["sweeps"])
    def create_sweep(body: SweepCreate, svc: Svc, key: IdempotencyKeyHeader = None):
        def create(claim):
            sweep, _ = svc.create_sweep(body.base, body.grid, name=body.name, priority=body.priority,
                                        max_attempts=body.max_attempts, idempotency=claim)
            return sweep_out(svc, sweep).model_dump(mode="json")

        return svc.idempotent("sweeps", key, body.model_dump(mode="json"), create=create,
                              replay=lambda sweep_id: sweep_out(svc, svc.get_sweep(sweep_id)).model_dump(mode="json"))

    @app.get("/api/sweeps/{sweep_id}", response_model=SweepOut, dependencies=read, tags=["sweeps"])
    def get_sweep(sweep_id: JobId, svc: Svc):
        return sweep_out(svc, svc.get_sweep(sweep_id))

    @app.get("/api/sweeps/{sweep_id}/curves", dependencies=read, tags=["sweeps"])
    def sweep_curves(
        sweep_id: JobId, svc: Svc,
        name: Annotated[str, Query(min_length=1, max_length=64)] = "eval/success_rate",
        x: Annotated[Literal["env_steps", "epoch"], Query()] = "env_steps",
        points: Annotated[int, Query(ge=2, le=2000)] = 200,
    ):
        return svc.sweep_curves(sweep_id, name, x=x, points=points)

    # --- workers and health ----------------------------------------------------------------------

    @app.get("/api/workers", response_model=list[WorkerOut], dependencies=read, tags=["service"])
    def workers(svc: Svc):
        return [WorkerOut.model_validate({**{k: getattr(w, k) for k in WorkerOut.model_fields if k != "alive"}, "alive": svc.worker_alive(w)})
                for w in svc.list_workers()]

    @app.get("/api/health", response_model=Health, tags=["service"])
    async def health(svc: Svc):
        h = await small_read(svc.health)
        return JSONResponse(h, status_code=200 if h["status"] == "ok" else 503)

    if STATIC_DIR.is_dir():
        app.mount("/", StaticFiles(directory=STATIC_DIR, html=True), name="static")
    assert set(X_AXES) == {"env_steps", "epoch"}
    return app
