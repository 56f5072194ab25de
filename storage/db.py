"""Engines, sessions and migrations. The SQLite specifics (WAL, busy_timeout, BEGIN IMMEDIATE) live here.

Never share an engine across ``fork()``: each process makes its own (workers spawn their job processes).
"""

from __future__ import annotations

import contextlib
import logging
import time
from pathlib import Path
from typing import Callable, Iterator, TypeVar

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError, OperationalError
from sqlalchemy.orm import Session, sessionmaker

SQLITE_BUSY_TIMEOUT_MS = 30_000
PG_CONNECT_TIMEOUT_S = 10
READ_ONLY = "dualarm_read_only"  # an execution option: this transaction only reads
MIGRATIONS_DIR = Path(__file__).resolve().parent.parent / "migrations"  # the migrations package
OUTAGE_S = 60.0  # how long a write that must not be dropped retries while the database is away
log = logging.getLogger("dualarm.db")
T = TypeVar("T")


def is_transient(exc: BaseException) -> bool:
    """An error that says the database is away for now (restarting, unreachable, locked past its timeout, its
    disk full), not that the statement is wrong: the same write may succeed later."""
    return isinstance(exc, OperationalError) or (isinstance(exc, DBAPIError) and exc.connection_invalidated)


def retry_transient(fn: Callable[[], T], *, within_s: float = OUTAGE_S, what: str = "database write",
                    sleep: Callable[[float], None] = time.sleep) -> T:
    """``fn()``, tried again with backoff (0.25 s doubling to 5 s) while it fails with a transient error, for up
    to ``within_s`` seconds; then the last error is raised. ``fn`` must be one whole transaction: a try that
    failed committed all of it or nothing (see ``DatabaseMetricSink.flush`` for the try whose commit's answer
    was lost)."""
    deadline, pause = time.monotonic() + within_s, 0.25
    while True:
        try:
            return fn()
        except Exception as exc:  # noqa: BLE001 - sorted just below
            if not is_transient(exc) or time.monotonic() + pause > deadline:
                raise
            log.warning("%s failed (%s: %s); trying again in %.2f s", what, type(exc).__name__,
                        str(exc).strip().splitlines()[0][:200], pause)
            sleep(pause)
            pause = min(5.0, pause * 2)


def is_sqlite(engine_or_url) -> bool:
    url = engine_or_url.url if isinstance(engine_or_url, Engine) else make_url(engine_or_url)
    return url.get_backend_name() == "sqlite"


def make_engine(url: str, **kwargs) -> Engine:
    """An engine for ``url``. SQLite: WAL, ``busy_timeout``, foreign keys, and every transaction started with
    ``BEGIN IMMEDIATE`` (a deferred read-then-write transaction gets SQLITE_BUSY at once, ignoring the timeout)."""
    if is_sqlite(url):
        database = make_url(url).database
        if database and database != ":memory:":
            Path(database).parent.mkdir(parents=True, exist_ok=True)
        else:  # an in-memory database gets SQLAlchemy's one-connection-per-thread pool, which takes no sizes
            kwargs.pop("pool_size", None), kwargs.pop("max_overflow", None)
        engine = create_engine(url, connect_args={"timeout": SQLITE_BUSY_TIMEOUT_MS / 1000}, **kwargs)

        @event.listens_for(engine, "connect")
        def _sqlite_connect(dbapi_connection, _record):
            dbapi_connection.isolation_level = None  # we emit BEGIN ourselves
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute("PRAGMA synchronous=NORMAL")
            cursor.close()

        @event.listens_for(engine, "begin")
        def _sqlite_begin(conn):
            # Reads (``Database.read``) begin deferred: under WAL they never wait for a writer.
            conn.exec_driver_sql("BEGIN" if conn.get_execution_options().get(READ_ONLY) else "BEGIN IMMEDIATE")

        return engine
    if "connect_timeout" not in make_url(url).query:  # fail within seconds, not the OS's TCP timeout, when the server is away
        kwargs.setdefault("connect_args", {}).setdefault("connect_timeout", PG_CONNECT_TIMEOUT_S)
    return create_engine(url, pool_pre_ping=True, **kwargs)


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


@contextlib.contextmanager
def transaction(sessions: sessionmaker[Session]) -> Iterator[Session]:
    """One unit of work: commit on success, roll back on error."""
    with sessions() as session, session.begin():
        yield session


def alembic_config(url: str):
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def upgrade(url: str, revision: str = "head") -> None:
    """Apply migrations up to ``revision`` (what ``dualarm serve`` / ``dualarm worker`` do on start)."""
    from alembic import command

    if not is_sqlite(url):
        command.upgrade(alembic_config(url), revision)  # PostgreSQL: migrations/env.py takes an advisory lock
        return
    make_engine(url).dispose()  # creates the file's folder; WAL is set on the first connection
    database = make_url(url).database
    if not database or database == ":memory:":
        command.upgrade(alembic_config(url), revision)
        return
    # Alembic reads the schema's version once and commits after each migration, so two processes starting
    # together on a new file could both apply one: one at a time, through a lock file beside the database.
    import fcntl

    with open(f"{database}.migrate.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str = "base") -> None:
    from alembic import command

    command.downgrade(alembic_config(url), revision)


class Database:
    """An engine and its session factory for one URL (one per process)."""

    def __init__(self, url: str, *, migrate: bool = True, **engine_kwargs) -> None:
        self.url = url
        if migrate:
            upgrade(url)
        self.engine = make_engine(url, **engine_kwargs)
        self.sessions = make_sessionmaker(self.engine)  # write transactions (BEGIN IMMEDIATE on SQLite)
        self.read_engine = self.engine.execution_options(**{READ_ONLY: True})
        self.read_sessions = make_sessionmaker(self.read_engine)

    def transaction(self):
        """A write transaction: commits at the end, rolls back on error."""
        return transaction(self.sessions)

    def read(self) -> Session:
        """A session for reads only (deferred transaction on SQLite: it never waits for a writer)."""
        return self.read_sessions()

    def read_connection(self):
        """A Core connection for reads only (cheaper than a session for a single small query)."""
        return self.read_engine.connect()

    @property
    def local_reads(self) -> bool:
        """Whether a small read is safe to make from an event loop: SQLite is a local file whose reads never
        wait for a writer under WAL; a server across the network can be slow or away."""
        return is_sqlite(self.engine)

    @property
    def backend(self) -> str:
        return self.engine.url.get_backend_name()

    def dispose(self) -> None:
        self.engine.dispose()
