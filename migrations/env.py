"""Alembic environment: runs migrations on the engine ``storage.db.make_engine`` makes (SQLite pragmas included)."""

from alembic import context
from sqlalchemy import text

from storage.db import is_sqlite, make_engine
from storage.models import Base

config = context.config
url = config.get_main_option("sqlalchemy.url")


def run_migrations_offline() -> None:
    context.configure(url=url, target_metadata=Base.metadata, literal_binds=True, render_as_batch=is_sqlite(url))
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            # SQLite cannot ALTER most things: batch mode rebuilds the table instead.
            context.configure(connection=connection, target_metadata=Base.metadata, render_as_batch=is_sqlite(url))
            with context.begin_transaction():
                if connection.dialect.name == "postgresql":
                    # Several processes (API, workers on many machines) start at once and each applies the
                    # migrations: one at a time, the others then find the schema at head. (SQLite: a lock
                    # file around the whole upgrade, in storage.db.upgrade.)
                    connection.execute(text("SELECT pg_advisory_xact_lock(727274)"))
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
