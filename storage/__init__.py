"""The storage layer: SQLAlchemy models, engines and sessions, migrations, queue operations, artifacts.

Which database backend is in use (SQLite or PostgreSQL) is known here and nowhere else. Imports nothing of
ours above it (no envs, no torch): the API process uses it too.
"""
