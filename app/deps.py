"""What routes depend on: the services of this process, the token checks for reads and writes, and the one
way a create runs (``Create``: idempotent per ``Idempotency-Key``).

Dependencies are ``async def``: a plain ``def`` one would cost each request a trip through the thread pool.
"""

from __future__ import annotations

import functools
import hmac
from typing import Annotated, Protocol

from fastapi import Depends, Header, HTTPException, Path as PathParam, Request
from pydantic import BaseModel
from starlette.concurrency import run_in_threadpool

from app.flights import SingleFlight
from app.services import Services
from app.services.idempotent import idempotent
from storage.idempotency import KeyClaim


async def services(request: Request) -> Services:
    return request.app.state.services


Svc = Annotated[Services, Depends(services)]


def _token_ok(request: Request) -> bool:
    token = request.app.state.settings.api_token
    scheme, _, given = request.headers.get("authorization", "").partition(" ")
    return scheme.lower() == "bearer" and hmac.compare_digest(given.encode(), token.encode())


async def require_write(request: Request) -> None:
    if request.app.state.settings.api_token and not _token_ok(request):
        raise HTTPException(401, "this server needs 'Authorization: Bearer <token>' for writes (DUALARM_API_TOKEN)",
                            headers={"WWW-Authenticate": "Bearer"})


async def require_read(request: Request) -> None:
    settings = request.app.state.settings
    if settings.api_token and settings.read_requires_token and not _token_ok(request):
        raise HTTPException(401, "this server needs 'Authorization: Bearer <token>' for reads (DUALARM_READ_REQUIRES_TOKEN)",
                            headers={"WWW-Authenticate": "Bearer"})


WRITE = [Depends(require_write)]
READ = [Depends(require_read)]


async def small_read(svc: Services, fn, *args, **kwargs):
    """One small read (a cache check, health): in the event loop where the database's reads are local
    (SQLite), in the thread pool elsewhere, where a database that is slow or down must not stall every
    request of the process."""
    if svc.db.local_reads:
        return fn(*args, **kwargs)
    return await run_in_threadpool(functools.partial(fn, *args, **kwargs))


async def flights(request: Request):
    """The process's ``SingleFlight``: concurrent cache misses of one key share one computation."""
    return request.app.state.flights


Flights = Annotated[SingleFlight, Depends(flights)]
JobId = Annotated[int, PathParam(ge=1, le=2**62)]
# The same key with the same request creates nothing the second time and returns the first response
# (storage/idempotency.py); kept 24 h.
IdempotencyKey = Annotated[str | None, Header(
    alias="Idempotency-Key", min_length=1, max_length=255,
    description="any unique string per intended create (a UUID): a retry with the same key and request returns the "
                "first response and creates nothing; the same key with another request is a 422; keys are kept 24 h",
)]


class Submits(Protocol):
    """What a resource's service offers its create route: queue the body, and answer a resource as its schema."""

    def submit(self, body, *, idempotency: KeyClaim | None = None) -> BaseModel: ...

    def out(self, resource_id: int) -> BaseModel: ...


class Creates:
    """The one way every create route runs: ``service.submit(body)`` once per ``Idempotency-Key`` (the key is
    recorded in the create's own transaction, ``app.services.idempotent``); a retry with the same key and body
    gets the first response, one with another body a 422 naming the header."""

    def __init__(self, svc: Services, key: str | None) -> None:
        self.svc, self.key = svc, key

    def __call__(self, scope: str, service: Submits, body: BaseModel) -> dict:
        return idempotent(self.svc.db, scope, self.key, body.model_dump(mode="json"),
                          create=lambda claim: service.submit(body, idempotency=claim).model_dump(mode="json"),
                          replay=lambda resource_id: service.out(resource_id).model_dump(mode="json"))


async def creates(svc: Svc, key: IdempotencyKey = None) -> Creates:
    return Creates(svc, key)


Create = Annotated[Creates, Depends(creates)]
