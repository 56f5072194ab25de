"""What the services raise; ``app.errors`` turns each into its status code and documented body."""

from __future__ import annotations

from typing import Any


class NotFound(LookupError):
    """404: no such run, evaluation, episode, sweep or file."""


class Conflict(RuntimeError):
    """409: the resource is in a state that refuses the request (cancel a finished job, delete a running run)."""


class BadRequest(ValueError):
    """422: input that passed the schema but not the data; ``loc`` names the field as FastAPI's errors do."""

    def __init__(self, loc: list, msg: str, value: Any = None) -> None:
        super().__init__(msg)
        self.loc, self.msg, self.value = loc, msg, value
