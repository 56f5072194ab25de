"""Bundles: ``GET /api/studies/{id}/bundle`` and ``GET /api/runs/{id}/bundle`` (a study or a run with all its
records and files as one ``.tar.gz``), ``POST /api/imports`` (take one in), ``GET /api/imports`` (docs/BUNDLES.md)."""

import os
import tempfile

from fastapi import APIRouter, Query, Request
from fastapi.responses import FileResponse
from starlette.background import BackgroundTask
from starlette.concurrency import run_in_threadpool

from app.deps import READ, WRITE, JobId, Svc
from app.errors import responses
from app.schemas import ImportOut
from app.services.bundles import MEDIA_TYPE
from jobs.vocabulary import BundleModels, ImportUnfinished

router = APIRouter(tags=["bundles"])
SPOOL_BYTES = 16 << 20  # an upload this large stays in memory; a larger one goes to a temporary file
MODELS = Query("needed", description="needed: the models the evaluations still queued will read; all: every run's final "
                                     "and best model (4.0 MB each with the demos preset's 2 x 256 networks)")
UNFINISHED = Query("queue", description="the bundle's unfinished jobs: queue (again, from the start) or cancel (taken "
                                        "in cancelled, their study too: the import starts no work here)")
BUNDLE = {200: {"content": {MEDIA_TYPE: {}}, "description": "the bundle (a gzipped tar: manifest.json, records/, files/)"}}


def _file(path, name) -> FileResponse:
    return FileResponse(path, media_type=MEDIA_TYPE, filename=name, background=BackgroundTask(os.unlink, path))


@router.get("/api/studies/{study_id}/bundle", dependencies=READ, responses={**BUNDLE, **responses(401, 404)})
def study_bundle(study_id: JobId, svc: Svc, models: BundleModels = MODELS):
    """The study, its runs and evaluations with their records and files: what another service imports to
    hold it (and go on with what had not finished)."""
    return _file(*svc.bundles.export_study(study_id, models))


@router.get("/api/runs/{run_id}/bundle", dependencies=READ, responses={**BUNDLE, **responses(401, 404)})
def run_bundle(run_id: JobId, svc: Svc, models: BundleModels = MODELS):
    """The run and every evaluation of it, with their records and files."""
    return _file(*svc.bundles.export_runs([run_id], models))


@router.post("/api/imports", status_code=201, response_model=ImportOut, dependencies=WRITE, responses=responses(401, 409),
             openapi_extra={"requestBody": {"required": True, "content": {MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}}}}})
async def import_bundle(request: Request, svc: Svc, unfinished: ImportUnfinished = UNFINISHED):
    """Take in a bundle (the body: the file as it was exported). 201 with the ids its jobs got here; 409 if it
    was imported before; 422 naming what is wrong with one that cannot be taken in (nothing is written then)."""
    with tempfile.SpooledTemporaryFile(max_size=SPOOL_BYTES) as f:
        async for chunk in request.stream():
            f.write(chunk)
        f.seek(0)
        return await run_in_threadpool(svc.bundles.import_bundle, f, unfinished)


@router.get("/api/imports", response_model=list[ImportOut], dependencies=READ, responses=responses(401))
def list_imports(svc: Svc):
    return svc.bundles.list_imports()


@router.get("/api/imports/{import_id}", response_model=ImportOut, dependencies=READ, responses=responses(401, 404))
def get_import(import_id: JobId, svc: Svc):
    return svc.bundles.get_import(import_id)
