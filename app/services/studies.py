"""Studies: a definition's training grid queued as runs, the evaluations queued on each run as it succeeds
(``storage.studies``), their progress, cancel, and the report with the paper's five panels
(``app.services.study_report``)."""

from __future__ import annotations

import collections
import datetime as dt
from typing import Any, Iterator, Sequence

import numpy as np
from sqlalchemy import select, update

from app.schemas import StudyCreate, StudyOut
from app.services.study_report import (
    EvalInfo, RunInfo, disturbance_panel, judge_runs, learning_panel, missing_evaluations, panel_rows, peg_offset_panel,
    q_desired_panel, transfer_panel,
)
from app.services.curves import csv_chunks
from app.services.errors import NotFound
from app.services.metrics import MetricService
from app.services.runs import RunService
from envs.recording import EpisodeRecording
from jobs.validation import InvalidInput, validate_train_config
from jobs.artifacts import reference_key
from jobs.study import ReportSettings, StudyError, applies, plan
from jobs.vocabulary import FINISHED, STUDY_PANELS, SUCCESS_METRIC, JobStatus, StudyStatus
from storage import queue
from storage.artifacts import LocalArtifactStore
from storage.db import Database
from storage.idempotency import KeyClaim
from storage.idempotency import record as record_key
from storage.models import EvaluationEpisode, Job, RecordedEpisode, Study, utcnow
from storage.studies import create_study, lock_study

PANEL_OF_KIND = {"disturbance_recovery": "disturbance", "peg_offset": "peg_offset", "transfer": "transfer"}


class StudyService:
    def __init__(self, db: Database, store: LocalArtifactStore, runs: RunService, metrics: MetricService, *, max_runs: int) -> None:
        self.db, self.store, self.runs, self.metrics, self.max_runs = db, store, runs, metrics, max_runs

    # --- create, read, cancel --------------------------------------------------------------------

    def create(self, definition: str, *, name: str | None, overrides: dict[str, Any], priority: int,
               reuse_runs: bool = False, idempotency: KeyClaim | None = None) -> StudyOut:
        """Queue a study: its definition with ``overrides``, its runs at ``priority``; with ``reuse_runs`` a run
        already queued, running or trained with exactly a grid point's config (and in no study) is taken as
        that point's run instead of a new one (``storage.studies.reuse_run``)."""
        try:
            p = plan(definition, overrides, max_runs=self.max_runs)
        except StudyError as exc:
            raise exc.under("overrides") from None
        for config in p.runs:
            try:
                self.runs.check(config)
            except InvalidInput as exc:
                raise exc.under("overrides") from None
        evaluations = [{"panel": e.panel, "config": e.config, "only": e.only, "episodes": e.episodes} for e in p.evaluations]
        with self.db.transaction() as s:
            study = create_study(s, name=name, definition=definition, spec=p.spec.model_dump(mode="json"), evaluations=evaluations)
            study_id = study.id
            if idempotency is not None:
                record_key(s, idempotency, study_id)  # the runs follow: a retry of a study cut short returns it as it is
        for config in p.runs:
            if reuse_runs and queue.reuse_for_study(self.db, study_id, config.model_dump(mode="json")) is not None:
                continue
            self.runs.create(config, priority=priority, max_attempts=p.spec.max_attempts, study_id=study_id)
        return self.get(study_id)

    def submit(self, body: StudyCreate, *, idempotency: KeyClaim | None = None) -> StudyOut:
        """The create route's call (``app.deps.Creates``)."""
        return self.create(body.study, name=body.name, overrides=body.overrides, priority=body.priority,
                           reuse_runs=body.reuse_runs, idempotency=idempotency)

    def out(self, study_id: int) -> StudyOut:
        return self.get(study_id)

    def row(self, study_id: int) -> Study:
        with self.db.read() as s:
            study = s.get(Study, study_id)
        if study is None:
            raise NotFound(f"no study with id {study_id}")
        return study

    def _jobs(self, study_id: int) -> list[Job]:
        with self.db.read() as s:
            return list(s.scalars(select(Job).where(Job.study_id == study_id).order_by(Job.id)))

    def list(self, limit: int = 100) -> list[StudyOut]:
        with self.db.read() as s:
            studies = list(s.scalars(select(Study).order_by(Study.id.desc()).limit(limit)))
        return [self._out(study, self._jobs(study.id)) for study in studies]

    def get(self, study_id: int) -> StudyOut:
        study = self.row(study_id)
        return self._out(study, self._jobs(study_id))

    def _out(self, study: Study, jobs: list[Job]) -> StudyOut:
        runs = [j for j in jobs if j.kind == "train"]
        evals = [j for j in jobs if j.kind == "evaluate"]
        # A run that failed or was cancelled gets no evaluations: they are not planned any more.
        planned = sum(1 for r in runs if r.status not in (JobStatus.FAILED, JobStatus.CANCELLED)
                      for e in study.evaluations if applies(e["only"], r.config))
        planned = max(planned, len(evals))
        # Progress: every job planned counts one, a finished job 1, a job part-done its fraction (evaluations
        # not queued yet: 0).
        done = sum(1.0 if j.status in FINISHED else j.progress for j in jobs)
        total = len(runs) + planned
        finished = all(j.status in FINISHED for j in jobs) and len(evals) >= planned
        if study.cancelled_at is not None:
            status = StudyStatus.CANCELLED
        elif finished:
            status = StudyStatus.FINISHED
        elif any(j.status == JobStatus.RUNNING for j in jobs):
            status = StudyStatus.RUNNING
        else:
            status = StudyStatus.QUEUED
        return StudyOut(**{
            "id": study.id, "name": study.name, "definition": study.definition, "spec": study.spec,
            "created_at": study.created_at, "cancelled_at": study.cancelled_at, "status": status,
            "runs": dict(collections.Counter(r.status for r in runs)),
            "evaluations": dict(collections.Counter(e.status for e in evals)),
            "evaluations_planned": planned, "run_ids": [r.id for r in runs], "evaluation_ids": [e.id for e in evals],
            "jobs_total": total, "jobs_finished": sum(1 for j in jobs if j.status in FINISHED),
            "progress": (done / total) if total else 1.0,
        })

    def cancel(self, study_id: int) -> StudyOut:
        """Stop a study: nothing more is queued for it, and each of its unfinished jobs is cancelled (a running
        one stops at its next check and keeps what it wrote)."""
        self.row(study_id)
        with self.db.transaction() as s:
            study = lock_study(s, study_id)
            if study.cancelled_at is None:
                s.execute(update(Study).where(Study.id == study_id).values(cancelled_at=utcnow()))
        for job in self._jobs(study_id):
            if job.status not in FINISHED:
                try:
                    queue.cancel(self.db, job.id)
                except queue.JobFinished:
                    pass  # it finished meanwhile
        return self.get(study_id)

    # --- the report ----------------------------------------------------------------------------------

    def report(self, study_id: int, clearance_mm: Sequence[float] | None = None) -> dict:
        """The study's report; with ``clearance_mm``, of the runs at those clearances only (and their evaluations):
        a part of the study that has finished can be judged while the rest trains (a claim about a clearance
        outside it is not judged)."""
        study = self.row(study_id)
        all_jobs = self._jobs(study_id)
        runs_jobs = [j for j in all_jobs if j.kind == "train"]
        scope = self._scope(runs_jobs, clearance_mm)
        if scope is not None:
            runs_jobs = [j for j in runs_jobs if float(j.clearance_mm) in scope]
            kept = {j.id for j in runs_jobs}
            jobs = [j for j in all_jobs if (j.id if j.kind == "train" else j.run_id) in kept]
        else:
            jobs = all_jobs
        presets = {j.id: validate_train_config(j.config).resolved_preset() for j in runs_jobs}
        runs = [RunInfo(id=j.id, action_space=j.action_space, clearance_mm=float(j.clearance_mm), seed=int(j.seed),
                        status=j.status, max_episode_steps=presets[j.id].env.max_episode_steps, code=(j.provenance or {}).get("code"),
                        eval_episodes=presets[j.id].eval.episodes)
                for j in runs_jobs]
        evals = [EvalInfo(id=j.id, run_id=j.run_id, panel=PANEL_OF_KIND.get(j.config.get("kind"), "other"), status=j.status,
                          model=(j.result or {}).get("model"))
                 for j in jobs if j.kind == "evaluate"]
        episodes = self._episodes([e.id for e in evals])
        only = {e["panel"]: e["only"] for e in study.evaluations}
        config_of = {j.id: j.config for j in runs_jobs}

        def applies_to(panel):
            return lambda r: panel in only and applies(only[panel], config_of[r.id])

        settings = ReportSettings.model_validate(study.spec.get("report", {}))
        series = {j.id: {x: self._series(j, x) for x in ("env_steps", "epoch")} for j in runs_jobs}
        judged = judge_runs(runs, series, converged=settings.converged, converge_k=settings.converge_k)
        common = {"judged": judged, "budget_env_steps": settings.budget_env_steps}
        disturbance = disturbance_panel(runs, evals, episodes, edges=settings.disturbance_bins_mm, recovered=settings.recovered,
                                        applies=applies_to("disturbance"), **common)
        jp_missing, _ = missing_evaluations([r for r in runs if r.action_space == "joint_position"], evals, "disturbance",
                                            applies_to("disturbance"))
        panels = {
            "learning": learning_panel(runs, series, converged=settings.converged, converge_k=settings.converge_k,
                                       budget_env_steps=settings.budget_env_steps, scope=scope),
            "disturbance": disturbance,
            "peg_offset": peg_offset_panel(runs, evals, episodes, applies=applies_to("peg_offset"), **common),
            "q_desired": q_desired_panel(runs, self._q_desired(runs, evals, episodes), jp_missing, **common),
            "transfer": transfer_panel(runs, evals, episodes, applies=applies_to("transfer"), **common),
        }
        query = "" if scope is None else "?" + "&".join(f"clearance_mm={c:g}" for c in scope)
        for name, panel in panels.items():
            panel["csv_url"] = f"/api/studies/{study_id}/report/{name}.csv{query}"
        provenance = collections.Counter((j.provenance or {}).get("code") or "unknown" for j in jobs if j.status != JobStatus.QUEUED)
        versions = {}
        for j in jobs:
            for key in ("python", "torch", "stable_baselines3", "gymnasium", "pybullet", "numpy"):
                if j.provenance and j.provenance.get(key):
                    versions.setdefault(key, set()).add(j.provenance[key])
        return {"study": self._out(study, all_jobs), "panels": panels,
                "scope": {"clearance_mm": None if scope is None else sorted(scope, reverse=True),
                          "run_ids": sorted(j.id for j in runs_jobs)},
                "provenance": {"code": dict(provenance), **{k: sorted(v) for k, v in versions.items()},
                               "hosts": sorted({(j.provenance or {}).get("host") for j in jobs if j.provenance and j.provenance.get("host")})},
                "generated_at": dt.datetime.now(dt.timezone.utc)}

    @staticmethod
    def _scope(runs_jobs: list[Job], clearance_mm: Sequence[float] | None) -> tuple[float, ...] | None:
        """The clearances a report is restricted to (None: the whole study); each must be one of the study's."""
        if not clearance_mm:
            return None
        allowed = sorted({float(j.clearance_mm) for j in runs_jobs}, reverse=True)
        for value in clearance_mm:
            if float(value) not in allowed:
                raise InvalidInput.one(["query", "clearance_mm"], f"clearance_mm must be one of the study's clearances {allowed}",
                                       value, message=f"clearance_mm={value:g} is not one of the study's clearances {allowed}")
        return tuple(sorted({float(v) for v in clearance_mm}, reverse=True))

    def csv(self, study_id: int, panel: str, clearance_mm: Sequence[float] | None = None) -> Iterator[str]:
        if panel not in STUDY_PANELS:
            raise InvalidInput.one(["path", "panel"], f"panel must be one of {list(STUDY_PANELS)}", panel)
        data = self.report(study_id, clearance_mm)
        jobs = {j.id: j for j in self._jobs(study_id)}
        code_of = {i: (j.provenance or {}).get("code") for i, j in jobs.items()}
        header, rows = panel_rows(data["panels"][panel], code_of)
        return csv_chunks(header, rows)

    def _series(self, run: Job, x: str) -> tuple[np.ndarray, np.ndarray]:
        try:
            metric = self.metrics.resolve(run.id, SUCCESS_METRIC, run)
        except InvalidInput:  # no evaluation yet
            return np.zeros(0), np.zeros(0)
        return self.metrics.curve(run, metric, x)

    def _episodes(self, evaluation_ids: list[int]) -> dict[int, list[dict]]:
        out: dict[int, list[dict]] = collections.defaultdict(list)
        if not evaluation_ids:
            return out
        with self.db.read() as s:
            rows = s.scalars(select(EvaluationEpisode).where(EvaluationEpisode.job_id.in_(evaluation_ids))
                             .order_by(EvaluationEpisode.job_id, EvaluationEpisode.setting, EvaluationEpisode.episode)).all()
        for r in rows:
            out[r.job_id].append({"setting": r.setting, "episode": r.episode, "success": r.success, "physical_success": r.physical_success,
                                  "first_success_step": r.first_success_step, "episode_length": r.episode_length,
                                  "ee_offset_mm": r.ee_offset_mm, "disturbance_n": r.disturbance_n,
                                  "reference_success": r.reference_success})
        return out

    def _q_desired(self, runs: list[RunInfo], evals: list[EvalInfo], episodes: dict[int, list[dict]]) -> dict | None:
        """The recorded disturbance episode of a joint-position run with the largest push (then the lowest run
        id and episode): the paper's figure shows a policy reacting to a push, and a push of a few newtons
        shows nothing."""
        jp = {r.id for r in runs if r.action_space == "joint_position"}
        ids = [e.id for e in evals if e.panel == "disturbance" and e.run_id in jp]
        if not ids:
            return None
        with self.db.read() as s:
            recorded = list(s.scalars(select(RecordedEpisode).where(RecordedEpisode.job_id.in_(ids))
                                      .order_by(RecordedEpisode.run_id, RecordedEpisode.episode)))
        force = {(e_id, row["episode"]): row["disturbance_n"] or 0.0 for e_id, rows in episodes.items() for row in rows}
        for ep in sorted(recorded, key=lambda r: -force.get((r.job_id, r.episode), 0.0)):  # stable: run id, episode
            if not self.store.exists(ep.artifact_key):
                continue
            rec = EpisodeRecording.from_bytes(self.store.get_bytes(ep.artifact_key))
            if np.isnan(rec.q_target).all():  # a recording from before q_desired was kept
                continue
            ref_key = reference_key(ep.artifact_key)
            reference = (EpisodeRecording.from_bytes(self.store.get_bytes(ref_key)).q_target
                         if self.store.exists(ref_key) else None)
            return {"run_id": ep.run_id, "evaluation_id": ep.job_id, "episode_id": ep.id,
                    "disturbance_n": force.get((ep.job_id, ep.episode)), "q_desired": rec.q_target,
                    "disturbance_active": rec.disturbance_active, "reference_q_desired": reference}
        return None

