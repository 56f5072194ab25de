"""Alembic migrations (a package so that an installed ``dualarm`` finds them next to its code)."""
