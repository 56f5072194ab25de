"""Request and response bodies of the REST API (pydantic; they make the OpenAPI schema at /docs), one module per
resource; every name is importable from here."""

from app.schemas.common import ErrorOut, MaxAttempts, PROVENANCE, Page, Priority, T, ValidationErrorItem, ValidationErrorOut, _Out
from app.schemas.runs import MetricName, MetricPointOut, MetricSeries, RunConfigOut, RunCreate, RunOut
from app.schemas.evaluations import EpisodeOut, EvaluationCreate, EvaluationEpisodeOut, EvaluationOut
from app.schemas.sweeps import SweepCreate, SweepOut
from app.schemas.studies import StudyClaim, StudyCreate, StudyOut, StudyPanelOut, StudyReport
from app.schemas.service import Health, Meta, WorkerOut
from app.schemas.bundles import ImportOut

__all__ = [
    "ErrorOut",
    "MaxAttempts",
    "PROVENANCE",
    "Page",
    "Priority",
    "T",
    "ValidationErrorItem",
    "ValidationErrorOut",
    "_Out",
    "MetricName",
    "MetricPointOut",
    "MetricSeries",
    "RunConfigOut",
    "RunCreate",
    "RunOut",
    "EpisodeOut",
    "EvaluationCreate",
    "EvaluationEpisodeOut",
    "EvaluationOut",
    "SweepCreate",
    "SweepOut",
    "StudyClaim",
    "StudyCreate",
    "StudyOut",
    "StudyPanelOut",
    "StudyReport",
    "Health",
    "Meta",
    "WorkerOut",
    "ImportOut",
]
