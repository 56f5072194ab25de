"""``/api/studies``: the paper's study as one object (docs/STUDIES.md)."""

from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from app.deps import READ, WRITE, Create, JobId, Svc
from app.errors import responses
from app.schemas import StudyCreate, StudyOut, StudyReport
from jobs.vocabulary import StudyPanel

router = APIRouter(prefix="/api/studies", tags=["studies"])


@router.post("", status_code=201, response_model=StudyOut, dependencies=WRITE, responses=responses(401))
def create_study(body: StudyCreate, svc: Svc, create: Create):
    return create("studies", svc.studies, body)


@router.get("", response_model=list[StudyOut], dependencies=READ, responses=responses(401))
def list_studies(svc: Svc):
    return svc.studies.list()


@router.get("/{study_id}", response_model=StudyOut, dependencies=READ, responses=responses(401, 404))
def get_study(study_id: JobId, svc: Svc):
    return svc.studies.get(study_id)


@router.post("/{study_id}/cancel", status_code=202, response_model=StudyOut, dependencies=WRITE, responses=responses(401, 404))
def cancel_study(study_id: JobId, svc: Svc):
    return svc.studies.cancel(study_id)


ClearanceScope = Annotated[list[float] | None, Query(
    description="only the runs at these clearances (repeatable; each one of the study's): a finished part of a study "
                "judged while the rest trains; a claim about another clearance is not judged")]


@router.get("/{study_id}/report", response_model=StudyReport, dependencies=READ, responses=responses(401, 404))
def study_report(study_id: JobId, svc: Svc, clearance_mm: ClearanceScope = None):
    return svc.studies.report(study_id, clearance_mm)


@router.get("/{study_id}/report/{panel}.csv", dependencies=READ, responses={
    200: {"content": {"text/csv": {}}, "description": "the panel's data as one table, with the code versions behind each row"},
    **responses(401, 404)})
async def study_report_csv(study_id: JobId, panel: StudyPanel, svc: Svc, clearance_mm: ClearanceScope = None):
    chunks = await run_in_threadpool(svc.studies.csv, study_id, panel, clearance_mm)
    return StreamingResponse(chunks, media_type="text/csv",
                             headers={"Content-Disposition": f'attachment; filename="study{study_id}_{panel}.csv"'})
