"""Creates that a retry cannot repeat: the ``Idempotency-Key`` protocol over ``storage.idempotency``."""

from __future__ import annotations

from typing import Any, Callable

from sqlalchemy.exc import IntegrityError

from storage import idempotency
from storage.db import Database
from storage.idempotency import KeyClaim
from jobs.validation import InvalidInput


def idempotent(db: Database, scope: str, key: str | None, request: Any, create: Callable[[KeyClaim | None], dict],
               replay: Callable[[int], dict]) -> dict:
    """Run ``create`` (which records the key in its own transaction) once per (scope, key); a retry with the
    same request gets the first response (``replay(resource_id)`` if it was never stored), one with another
    request a 422 naming the header. Without a key: just ``create(None)``."""
    if key is None:
        return create(None)
    claim = KeyClaim(scope=scope, key=key, request_hash=idempotency.fingerprint(request))
    existing = idempotency.find(db, scope, key)
    if existing is None:
        try:
            response = create(claim)
        except IntegrityError:  # a concurrent request with this key committed first: answer like a retry
            existing = idempotency.find(db, scope, key)
            if existing is None:
                raise
        else:
            idempotency.save_response(db, claim, response)
            return response
    if existing.request_hash != claim.request_hash:
        raise InvalidInput.one(["header", "Idempotency-Key"],
                         f"Idempotency-Key {key!r} was already used with another request (kept "
                         f"{idempotency.KEY_TTL.total_seconds() / 3600:g} h from its first use); send a new key for a new request", key)
    return existing.response if existing.response is not None else replay(existing.resource_id)
