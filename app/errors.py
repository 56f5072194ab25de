"""Errors as HTTP: each exception of the services, the domain and the database becomes its status with a
documented body, and the routes declare which of them they can answer (``responses(...)``), so the OpenAPI
document is the real contract.

- 401 ``ErrorOut``: a token is set (``DUALARM_API_TOKEN``) and the request lacks it (``WWW-Authenticate``).
- 404 ``ErrorOut``: no such resource. 405 ``ErrorOut`` with ``Allow``: the path exists, the method does not.
- 409 ``ErrorOut``: the resource's state refuses the request.
- 422 ``ValidationErrorOut``: FastAPI's shape (``type``, ``loc``, ``msg``, ``input``) for every invalid input,
  whether the schema, the config's own rules or the data refused it.
- 503 ``ErrorOut`` with ``Retry-After``: the database is unavailable (away, locked, its disk full).
"""

from __future__ import annotations

import re

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from sqlalchemy.exc import OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.schemas import ErrorOut, ValidationErrorOut
from app.services.errors import Conflict, NotFound
from jobs.validation import InvalidInput

_DESCRIPTIONS = {
    401: "a token is required (DUALARM_API_TOKEN) and was not sent",
    404: "no such resource",
    409: "the resource's state refuses the request",
    422: "invalid input: each item names the field (loc), the problem and the value",
    503: "the database is unavailable; try again after Retry-After seconds",
}
REQUEST_PARTS = (["body"], ["query"], ["path"], ["header"])  # where FastAPI's locs start
_MODELS = {401: ErrorOut, 404: ErrorOut, 409: ErrorOut, 422: ValidationErrorOut, 503: ErrorOut}


def responses(*codes: int) -> dict:
    """The ``responses=`` of a route that can answer ``codes`` (503 and 422 go on every route)."""
    return {code: {"model": _MODELS[code], "description": _DESCRIPTIONS[code]} for code in sorted({*codes, 422, 503})}


def install(app: FastAPI) -> None:
    @app.exception_handler(NotFound)
    async def _not_found(request, exc):
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(Conflict)
    async def _conflict(request, exc):
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.exception_handler(InvalidInput)
    async def _invalid_input(request, exc):
        # a loc relative to what was validated (a config, a grid, a definition) is inside the request's body
        detail = [{"type": e.get("type", "value_error"), "loc": e["loc"] if e["loc"][:1] in REQUEST_PARTS else ["body", *e["loc"]],
                   "msg": e["msg"], "input": e["input"]} for e in exc.errors]
        return JSONResponse({"detail": detail, "message": str(exc)}, status_code=422)

    @app.exception_handler(OperationalError)
    async def _database_unavailable(request, exc):
        # The database is away, locked past its timeout, refusing connections, or its disk is full: retry later.
        reason = str(exc.orig if exc.orig is not None else exc).strip().splitlines()[0][:300]
        return JSONResponse({"detail": f"the database is unavailable ({type(exc.orig or exc).__name__}: {reason}); try again later"},
                            status_code=503, headers={"Retry-After": "5"})

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        headers, status, detail = dict(exc.headers or {}), exc.status_code, exc.detail
        if status == 400:  # a body that is not even text (FastAPI's one 400): invalid input like any other, a 422
            return JSONResponse({"detail": [{"type": "json_invalid", "loc": ["body"], "msg": str(detail), "input": None}]},
                                status_code=422)
        allowed = _allowed(request)
        if status == 404 and allowed and request.method not in allowed:
            # an API path asked with a method it lacks fell through to the static files: that is a 405
            status, detail = 405, "Method Not Allowed"
        if status == 405:  # every method of every route on this path, not only the first route's
            headers["Allow"] = ", ".join(sorted(allowed or {"GET", "HEAD"}))
        return JSONResponse({"detail": detail}, status_code=status, headers=headers)


def _allowed(request: Request) -> set[str]:
    """The methods the OpenAPI document gives the request's path (none: not an API path)."""
    table = getattr(request.app.state, "allowed_methods", None)
    if table is None:  # built once, from the document itself: the header and the contract cannot disagree
        table = request.app.state.allowed_methods = [
            (re.compile("^" + re.sub(r"\\\{[^/]+?\\\}", "[^/]+", re.escape(path)) + "$"),
             {m.upper() for m in ops} | ({"HEAD"} if "get" in ops else set()))
            for path, ops in request.app.openapi()["paths"].items()
        ]
    return set().union(*(m for regex, m in table if regex.match(request.url.path)))
