"""Bundles: a study or a run as one file another service takes in (``app.services.bundles``)."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import Field

from app.schemas.common import _Out


class ImportOut(_Out):
    id: int
    bundle_id: str = Field(description="the bundle's id (its manifest's): a service takes a bundle in once")
    created_at: dt.datetime
    source: dict[str, Any] = Field(description="where the bundle was made: host, database backend, dualarm version")
    study_id: int | None = Field(description="the study it brought, under its id here; None for a bundle of runs")
    job_ids: dict[str, int] = Field(description="each job's id in the bundle -> its id here")
    summary: dict[str, Any] = Field(description="what it held: of (the study or runs exported), models, counts "
                                    "(rows per table), files, bytes, unfinished (queue or cancel, as asked), requeued "
                                    "(the jobs queued again from the start), cancelled (those taken in cancelled)")
