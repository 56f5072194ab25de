"""The storage layer's edges: artifact keys that would leave the store, and the migrations in offline mode (the
SQL a DBA applies by hand, made without a database)."""

import pytest

from storage.artifacts import LocalArtifactStore
from storage.db import alembic_config


@pytest.mark.parametrize("key", ["../outside", "runs/../../outside", "/etc/passwd", "", "runs/1/../../../x"])
def test_artifact_keys_that_leave_the_store_are_refused(tmp_path, key):
    store = LocalArtifactStore(tmp_path / "store")
    (tmp_path / "outside").write_bytes(b"secret")
    for op in (lambda: store.put_bytes(key, b"x"), lambda: store.get_bytes(key), lambda: store.exists(key),
               lambda: store.delete_prefix(key), lambda: store.workdir(key)):
        with pytest.raises(ValueError, match="inside the store"):
            op()
    assert (tmp_path / "outside").read_bytes() == b"secret"


def test_a_key_inside_the_store_round_trips(tmp_path):
    store = LocalArtifactStore(tmp_path)
    assert store.put_bytes("runs/1/a.bin", b"abc") == 3
    assert store.get_bytes("runs/1/a.bin") == b"abc" and store.size("runs/1/a.bin") == 3
    assert store.key_of(tmp_path / "runs" / "1" / "a.bin") == "runs/1/a.bin"
    assert not list((tmp_path / "runs" / "1").glob("*.part"))  # written beside and swapped in
    store.delete_prefix("runs/1")
    assert not store.exists("runs/1/a.bin")


@pytest.mark.parametrize("url, present, absent", [
    ("postgresql+psycopg://nobody@127.0.0.1:1/none", ["CREATE FUNCTION bump_jobs_revision", "CREATE CONSTRAINT TRIGGER jobs_revision"],
     ["pg_advisory_xact_lock"]),  # the advisory lock serialises concurrent starts online; a script needs none
    ("sqlite:////nonexistent/dir/x.db", ["CREATE TRIGGER jobs_revision_insert"], ["bump_jobs_revision()"]),
])
def test_migrations_render_their_sql_offline_without_a_database(url, present, absent, capsys):
    from alembic import command

    command.upgrade(alembic_config(url), "head", sql=True)  # offline: no connection is made (the host does not exist)
    sql = capsys.readouterr().out
    for words in ["CREATE TABLE jobs", "CREATE TABLE idempotency_keys", "alembic_version", *present]:
        assert words in sql, words
    for words in absent:
        assert words not in sql, words
