"""Idempotency keys for creates: the same key with the same request creates nothing the second time.

A client that lost the answer to a create (a dropped connection, an API restart) retries it with the same
``Idempotency-Key``; the key's row is written in the same transaction as what the request created (a run, an
evaluation, a sweep), so a request either created its resource *and* recorded the key, or neither. A retry
finds the row: with the same request fingerprint it gets the first response back (or, if the API died between
the commit and storing the response, the resource as it is now); with another fingerprint it is refused. Two
concurrent requests with one key: the second's insert of the key violates the primary key, its whole
transaction (its resource too) rolls back, and it answers like a retry.

Keys are kept ``KEY_TTL`` (24 h) from their first use; after that the key is free again.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import hashlib
import json
from typing import Any

from sqlalchemy import delete, select, update
from sqlalchemy.orm import Session

from storage.db import Database
from storage.models import IdempotencyKey, utcnow

KEY_TTL = dt.timedelta(hours=24)
KEY_MAX_LENGTH = 255


@dataclasses.dataclass(frozen=True)
class KeyClaim:
    """What a create records in its own transaction: ``record(session, claim, resource_id)``."""

    scope: str  # which create: "runs", "evaluations", "sweeps", "studies"
    key: str
    request_hash: str


def fingerprint(request: Any) -> str:
    """A stable hash of a request (its path parameters and body, as JSON-able data)."""
    return hashlib.sha256(json.dumps(request, sort_keys=True, separators=(",", ":"), default=str).encode()).hexdigest()


def find(db: Database, scope: str, key: str) -> IdempotencyKey | None:
    """The live row of ``key`` in ``scope``, or None (an expired one is deleted first: the key is free)."""
    cutoff = utcnow() - KEY_TTL
    with db.transaction() as s:
        s.execute(delete(IdempotencyKey).where(IdempotencyKey.created_at < cutoff))
        return s.scalars(select(IdempotencyKey).where(IdempotencyKey.scope == scope, IdempotencyKey.key == key)).first()


def record(s: Session, claim: KeyClaim, resource_id: int) -> None:
    """Record the key in the creating transaction (raises IntegrityError at flush if another request has it)."""
    s.add(IdempotencyKey(scope=claim.scope, key=claim.key, request_hash=claim.request_hash, resource_id=resource_id))
    s.flush()


def save_response(db: Database, claim: KeyClaim, response: dict[str, Any]) -> None:
    """Keep the first response, to answer retries with exactly it."""
    with db.transaction() as s:
        s.execute(update(IdempotencyKey).where(IdempotencyKey.scope == claim.scope, IdempotencyKey.key == claim.key)
                  .values(response=response))
