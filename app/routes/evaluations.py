"""``/api/runs/{id}/evaluations`` and ``/api/evaluations/{id}``."""

from fastapi import APIRouter

from app.deps import READ, WRITE, Create, JobId, Svc
from app.errors import responses
from app.schemas import EvaluationCreate, EvaluationOut

from jobs.validation import InvalidInput

router = APIRouter(tags=["evaluations"])


@router.post("/api/runs/{run_id}/evaluations", status_code=201, response_model=EvaluationOut, dependencies=WRITE,
             responses=responses(401, 404))
def create_evaluation(run_id: JobId, body: EvaluationCreate, svc: Svc, create: Create):
    if body.run_id is not None and body.run_id != run_id:
        raise InvalidInput.one(["body", "run_id"], f"run_id must match the path's run ({run_id}) or be left out", body.run_id)
    return create("evaluations", svc.evaluations, body.model_copy(update={"run_id": run_id}))


@router.get("/api/runs/{run_id}/evaluations", response_model=list[EvaluationOut], dependencies=READ, responses=responses(401, 404))
def list_evaluations(run_id: JobId, svc: Svc):
    return svc.evaluations.list(run_id)


@router.get("/api/evaluations/{evaluation_id}", response_model=EvaluationOut, dependencies=READ, responses=responses(401, 404))
def get_evaluation(evaluation_id: JobId, svc: Svc):
    return svc.evaluations.get(evaluation_id, with_episodes=True)


@router.post("/api/evaluations/{evaluation_id}/cancel", status_code=202, response_model=EvaluationOut, dependencies=WRITE,
             responses=responses(401, 404, 409))
def cancel_evaluation(evaluation_id: JobId, svc: Svc):
    return svc.evaluations.cancel(evaluation_id)
