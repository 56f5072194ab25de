"""The FastAPI app: the routers of ``app.routes`` over ``app.services``. Never imports torch or SB3.

``create_app(settings)`` builds it; the lifespan applies migrations and opens the database.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import anyio.to_thread
from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from app import errors
from app.flights import SingleFlight
from app.routes import bundles, episodes, evaluations, metrics, runs, service, studies, sweeps
from app.services import Services
from app.settings import Settings
from storage.artifacts import LocalArtifactStore
from storage.db import Database

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"


def app_from_env() -> FastAPI:
    """The app from the DUALARM_* environment (uvicorn's factory in each of several API processes)."""
    from app.settings import get_settings

    return create_app(get_settings())


def create_app(settings: Settings) -> FastAPI:
    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        # Handlers run in anyio's thread pool with one pooled database connection per thread (no request opens
        # and closes one of its own under load), plus a few for the event loop's small reads.
        anyio.to_thread.current_default_thread_limiter().total_tokens = settings.api_threads
        db = Database(settings.resolved_database_url, pool_size=settings.api_threads, max_overflow=4)  # migrates
        app.state.services = Services(db, LocalArtifactStore(settings.resolved_artifacts_dir),
                                      max_sweep_runs=settings.max_sweep_runs,
                                      worker_alive_s=max(settings.lease_s, 3 * settings.heartbeat_s))
        try:
            yield
        finally:
            db.dispose()

    app = FastAPI(
        title="dualarm", version="0.1.0", lifespan=lifespan,
        description="Dual-arm peg-in-hole with SAC + HER: training runs, evaluations, sweeps, curves, models, episodes.",
    )
    app.state.settings = settings
    app.state.flights = SingleFlight()
    errors.install(app)
    for module in (runs, metrics, evaluations, episodes, sweeps, studies, bundles, service):
        app.include_router(module.router)
    if STATIC_DIR.is_dir():
        app.mount("/", StaticFiles(directory=STATIC_DIR, html=True), name="static")
    return app
