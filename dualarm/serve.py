"""``dualarm serve``: the whole single-machine service on its embedded defaults.

Refuses to start if its API or replay port is taken. Applies migrations, starts ``DUALARM_WORKERS`` worker
processes (each ``dualarm worker``, in its own session so a terminal's Ctrl-C reaches only this process, and
ending when this process ends, however it ends: ``dualarm/supervision.py``) and the live replay server (``dualarm replay`` on
``DUALARM_VISER_PORT``; 0: none), and serves the FastAPI app with uvicorn on ``DUALARM_HOST``:
``DUALARM_PORT``. Ctrl-C / SIGTERM: uvicorn stops, then every worker gets one SIGTERM (a warm stop: its job
checkpoints and goes back to the queue), and after ``WORKER_STOP_GRACE_S`` a second one (cold), then a kill.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time

from app.settings import Settings
from dualarm.supervision import PortInUse, check_port_free, supervised_env

log = logging.getLogger("dualarm.serve")
WORKER_STOP_GRACE_S = 60.0


def _child_env(settings: Settings) -> dict[str, str]:
    return supervised_env({**os.environ, "DUALARM_DATA_DIR": str(settings.data_dir.resolve()),
                           "DUALARM_DATABASE_URL": settings.resolved_database_url,
                           "DUALARM_ARTIFACTS_DIR": str(settings.resolved_artifacts_dir)})


def start_workers(settings: Settings, n: int) -> list[subprocess.Popen]:
    env = _child_env(settings)
    return [
        subprocess.Popen([sys.executable, "-m", "dualarm.cli", "worker"], env=env, start_new_session=True)
        for _ in range(n)
    ]


def start_replay(settings: Settings) -> subprocess.Popen | None:
    if settings.viser_port == 0:
        return None
    env = _child_env(settings)
    return subprocess.Popen([sys.executable, "-m", "dualarm.cli", "replay", "--host", settings.host, "--port", str(settings.viser_port)],
                            env=env, start_new_session=True)


def stop_workers(procs: list[subprocess.Popen], grace_s: float = WORKER_STOP_GRACE_S) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("worker %d still busy after %.0f s: cold stop", p.pid, grace_s)
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(0)


def serve(settings: Settings) -> int:
    import uvicorn
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import SQLAlchemyError

    from app.main import create_app
    from storage.db import upgrade

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)
    # A taken port is an error before anything starts (uvicorn would fail only after the workers started, and
    # viser would silently move to the next port, so the printed and linked URLs would be wrong).
    try:
        check_port_free(settings.host, settings.port, "DUALARM_PORT (or --port)")
        check_port_free(settings.host, settings.viser_port, "DUALARM_VISER_PORT (0: no live replay server)")
    except PortInUse as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        upgrade(settings.resolved_database_url)
    except (OSError, SQLAlchemyError) as exc:  # a read-only or full data disk, a database that is away
        where = make_url(settings.resolved_database_url).render_as_string(hide_password=True)
        reason = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0][:300]
        print(f"error: the database at {where} cannot be opened and migrated ({type(exc).__name__}: {reason}); "
              f"check that the data directory {settings.data_dir.resolve()} (DUALARM_DATA_DIR) is writable and has "
              "free space, or that DUALARM_DATABASE_URL's server is up", file=sys.stderr)
        return 2
    # uvicorn re-raises the signal that stopped it once it has shut down; SIGTERM's default action would then
    # end this process before the `finally` below stops the workers and the replay server: exit normally instead.
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    workers = start_workers(settings, settings.workers)
    replay = start_replay(settings)
    log.info("dualarm: %d embedded worker(s); data in %s; http://%s:%d/ (API docs at /docs)%s",
             len(workers), settings.data_dir.resolve(), settings.host, settings.port,
             f"; live 3D replay on http://{settings.host}:{settings.viser_port}/" if replay else "")
    try:
        if settings.api_processes > 1:
            # Several API processes: each builds the app from the environment, so hand it these settings.
            for name, value in settings.model_dump().items():
                if value is not None:
                    os.environ[f"DUALARM_{name.upper()}"] = str(value)
            os.environ["DUALARM_DATABASE_URL"] = settings.resolved_database_url
            uvicorn.run("app.main:app_from_env", factory=True, host=settings.host, port=settings.port,
                        workers=settings.api_processes, log_level="info")
        else:
            uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="info")
    finally:
        if replay is not None:
            stop_workers([replay], grace_s=10)
        stop_workers(workers)
        log.info("dualarm: stopped")
    return 0
