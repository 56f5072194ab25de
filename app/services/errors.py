"""What the services raise; ``app.errors`` turns each into its status code and documented body."""

from __future__ import annotations


class NotFound(LookupError):
    """404: no such run, evaluation, episode, sweep or file."""


class Conflict(RuntimeError):
    """409: the resource is in a state that refuses the request (cancel a finished job, delete a running run)."""


# 422, input that passed the schema but not the data: ``jobs.validation.InvalidInput`` (``InvalidInput.one(loc,
# msg, value)``, ``loc`` starting at the request as FastAPI's errors do), the project's one invalid-input exception.
