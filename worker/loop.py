"""The worker: claims jobs, runs each in a spawned child process, renews its lease, forwards cancellation.

Stopping: the first SIGTERM (or SIGINT) is a warm stop: the running job is asked to stop, checkpoints, and
is given back to the queue (``queued``; the next worker resumes it); the worker then exits. A second one is a
cold stop: the child is killed and the job given back at once (it resumes from its last checkpoint).
A child that crashes costs the job an attempt (retried with backoff, then ``failed`` with its error); the
worker goes on with the next job.

This process never imports torch: it stays small; the child does the work.
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing as mp
import os
import signal
import socket
import time
import uuid
from pathlib import Path

from jobs.outcomes import Outcome, Stopped, Succeeded
from storage import queue
from worker import provenance
from storage.db import Database, retry_transient
from worker.child import ChildArgs, child_main

log = logging.getLogger("dualarm.worker")


@dataclasses.dataclass(frozen=True)
class WorkerOptions:
    database_url: str
    artifacts_dir: Path
    lease_s: float = 60.0
    heartbeat_s: float = 5.0
    poll_s: float = 2.0
    retry_backoff_s: float = 30.0
    device: str = "auto"
    torch_threads: int | None = 1
    kinds: tuple[str, ...] | None = None  # job kinds this worker takes (None: all)
    max_jobs: int | None = None  # exit after this many jobs (tests, batch use); None: run until stopped
    exit_when_idle: bool = False  # exit when the queue has nothing claimable (drain mode)
    idle_exit_s: float | None = None  # exit once the queue has had nothing claimable for this long (Slurm workers)

    def __post_init__(self) -> None:
        if self.heartbeat_s <= 0 or self.lease_s <= self.heartbeat_s:
            raise ValueError(f"lease_s ({self.lease_s}) must exceed heartbeat_s ({self.heartbeat_s}) > 0")
        if self.poll_s <= 0:
            raise ValueError(f"poll_s must be > 0 (got {self.poll_s})")
        if self.idle_exit_s is not None and self.idle_exit_s <= 0:
            raise ValueError(f"idle_exit_s must be > 0 (got {self.idle_exit_s})")


def slurm_identity(environ=os.environ) -> tuple[str | None, str | None]:
    """This process's Slurm job id (``<array id>_<task>`` for an array task) and node, or ``(None, None)``
    outside Slurm."""
    job = environ.get("SLURM_JOB_ID")
    if not job:
        return None, None
    array, task = environ.get("SLURM_ARRAY_JOB_ID"), environ.get("SLURM_ARRAY_TASK_ID")
    if array and task is not None:
        job = f"{array}_{task}"
    return job, environ.get("SLURMD_NODENAME") or None


def _detect_device(choice: str) -> str:
    if choice != "auto":
        return choice
    # Without importing torch here: the child resolves "auto" itself; this is what the worker reports.
    return "cuda" if Path("/proc/driver/nvidia/gpus").is_dir() and any(Path("/proc/driver/nvidia/gpus").iterdir()) else "cpu"


class Worker:
    def __init__(self, options: WorkerOptions, worker_id: str | None = None) -> None:
        self.options = options
        self.id = worker_id or f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self.device = _detect_device(options.device)
        self.stop_level = 0  # 0 running, 1 warm stop asked, 2 cold stop asked
        self.jobs_done = 0
        self.db: Database | None = None

    # --- signals ---------------------------------------------------------------------------------

    def install_signal_handlers(self) -> None:
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)

    def cold_stop(self, why: str) -> None:
        """Stop now (from any thread): the running job is killed and given back to the queue."""
        self.stop_level = 2
        log.warning("worker %s: %s: cold stop", self.id, why)

    def _on_signal(self, signum, _frame) -> None:
        self.stop_level = min(2, self.stop_level + 1)
        what = "warm stop: the current job checkpoints and goes back to the queue" if self.stop_level == 1 else "cold stop: killing the current job"
        log.warning("worker %s: %s received, %s", self.id, signal.Signals(signum).name, what)

    # --- main loop -------------------------------------------------------------------------------

    def run(self) -> int:
        o = self.options
        self.db = Database(o.database_url)  # applies migrations
        slurm_job, slurm_node = slurm_identity()
        queue.register_worker(self.db, self.id, socket.gethostname(), os.getpid(), self.device,
                              slurm_job_id=slurm_job, slurm_node=slurm_node)
        where = f", Slurm job {slurm_job} on {slurm_node}" if slurm_job else ""
        log.info("worker %s: started (device %s, lease %.0f s, database %s%s)", self.id, self.device, o.lease_s, self.db.backend, where)
        idle_since = time.monotonic()
        try:
            while self.stop_level == 0:
                if o.max_jobs is not None and self.jobs_done >= o.max_jobs:
                    break
                try:
                    job = queue.claim(self.db, self.id, o.lease_s, o.kinds)
                except Exception as exc:  # noqa: BLE001 - a locked or unreachable database: try again, never "idle"
                    log.error("worker %s: claim failed: %s: %s", self.id, type(exc).__name__, exc)
                    idle_since = time.monotonic()  # a database away is not an empty queue
                    self._sleep(o.poll_s)
                    continue
                if job is None:
                    if o.exit_when_idle:
                        break
                    if o.idle_exit_s is not None and time.monotonic() - idle_since >= o.idle_exit_s:
                        log.info("worker %s: nothing to claim for %.0f s: exiting", self.id, o.idle_exit_s)
                        break
                    self._safe(lambda: queue.worker_heartbeat(self.db, self.id, "idle", None))
                    self._sleep(o.poll_s)
                    continue
                try:
                    self.execute(job)
                except Exception as exc:  # noqa: BLE001 - e.g. the job process could not be started (EAGAIN, ENOMEM)
                    log.exception("worker %s: job %d could not be run", self.id, job.id)
                    error = f"the worker could not run the job: {type(exc).__name__}: {exc}"
                    self._safe(lambda: queue.fail(self.db, job.id, self.id, error, backoff_s=o.retry_backoff_s))
                self.jobs_done += 1
                idle_since = time.monotonic()
        finally:
            self._safe(lambda: queue.worker_heartbeat(self.db, self.id, "stopped", None))
            self.db.dispose()
            log.info("worker %s: stopped after %d job(s)", self.id, self.jobs_done)
        return 0

    def _sleep(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while self.stop_level == 0 and time.monotonic() < end:
            time.sleep(min(0.2, end - time.monotonic()))

    def _safe(self, fn):
        """A database call whose failure (a locked or unreachable database) must not kill the worker."""
        try:
            return fn()
        except Exception as exc:  # noqa: BLE001
            log.error("worker %s: database call failed: %s: %s", self.id, type(exc).__name__, exc)
            return None

    def _settling(self, fn, what: str):
        """A write that settles a job (complete, fail, give back): tried again while the database is away, for up
        to a lease (after that another worker may own the job, and the queue refuses a write from this one)."""
        return self._safe(lambda: retry_transient(fn, within_s=self.options.lease_s, what=f"worker {self.id}: {what}"))

    def execute(self, job) -> str:
        """Run one claimed job to its end; returns what became of it."""
        o = self.options
        log.info("worker %s: job %d (%s) attempt %d/%d", self.id, job.id, job.kind, job.attempts, job.max_attempts)
        self._safe(lambda: queue.worker_heartbeat(self.db, self.id, "busy", job.id))
        self._safe(lambda: queue.set_provenance(self.db, job.id, self.id, provenance.collect(
            device=self.device, torch_threads=o.torch_threads, worker_id=self.id)))
        ctx = mp.get_context("spawn")
        stop_event = ctx.Event()
        receiver, sender = ctx.Pipe(duplex=False)
        args = ChildArgs(
            job_id=job.id, kind=job.kind, database_url=o.database_url, artifacts_dir=str(o.artifacts_dir),
            device=o.device, torch_threads=o.torch_threads, parent_pid=os.getpid(),
        )
        child = ctx.Process(target=child_main, args=(args, stop_event, sender), name=f"dualarm-job-{job.id}", daemon=False)
        child.start()
        sender.close()
        outcome, reason = self._supervise(job, child, stop_event, receiver)
        if outcome is None and reason != "lost":
            try:
                if receiver.poll(0.5):  # the child may have sent its outcome just before it exited
                    outcome = receiver.recv()
            except (EOFError, OSError):
                pass
        child.join(timeout=30)
        if child.is_alive():
            child.kill()
            child.join()
        receiver.close()
        return self._settle(job, outcome, reason, child.exitcode)

    def _supervise(self, job, child, stop_event, receiver):
        """Heartbeat ``job`` while its process runs; returns ``(outcome, reason)``: the child's outcome (None if it
        sent none) and why this worker asked it to stop (``cancel`` | ``shutdown`` | ``lost``, or None)."""
        o = self.options
        reason = None
        renewed = time.monotonic()  # the last time the lease was renewed
        while True:
            if self._wait_for_outcome(receiver, o.heartbeat_s):
                try:
                    return receiver.recv(), reason
                except EOFError:  # the child died without an outcome
                    return None, reason
            if not child.is_alive():
                return None, reason
            lease = self._safe(lambda: queue.heartbeat(self.db, job.id, self.id, o.lease_s))
            self._safe(lambda: queue.worker_heartbeat(self.db, self.id, "stopping" if self.stop_level else "busy", job.id))
            if lease is not None and lease.held:
                renewed = time.monotonic()
            unrenewed = time.monotonic() - renewed > o.lease_s - o.heartbeat_s  # it may expire before the next try
            if (lease is not None and not lease.held) or unrenewed:
                # Another worker may own it (or soon): stop at once, never write beside the new owner.
                log.error("worker %s: %s the lease of job %d; killing its process", self.id,
                          "lost" if lease is not None else "could not renew", job.id)
                child.kill()
                return None, "lost"
            if lease is not None and lease.cancel_requested and reason is None:
                log.info("worker %s: job %d cancel requested; asking it to stop", self.id, job.id)
                reason = "cancel"
                stop_event.set()
            if self.stop_level >= 1 and reason is None:
                reason = "shutdown"
                stop_event.set()
            if self.stop_level >= 2:
                log.warning("worker %s: killing job %d (cold stop)", self.id, job.id)
                child.kill()
                return None, "shutdown"

    def _wait_for_outcome(self, receiver, seconds: float) -> bool:
        """Wait up to ``seconds`` for the child's outcome; return early (False) on a stop request, so that a stop
        is acted on within a fraction of a second instead of at the next heartbeat."""
        end = time.monotonic() + seconds
        level = self.stop_level
        while True:
            left = end - time.monotonic()
            if receiver.poll(max(0.0, min(0.25, left))):
                return True
            if left <= 0 or self.stop_level != level:
                return False

    def _settle(self, job, outcome: Outcome | None, reason, exitcode) -> str:
        o, db = self.options, self.db
        if reason == "lost":
            return "lost"
        if outcome is None:
            if reason == "shutdown":
                self._settling(lambda: queue.requeue(db, job.id, self.id), "give the job back")
                log.info("worker %s: job %d given back to the queue (cold stop)", self.id, job.id)
                return "queued"
            error = f"job process died without reporting (exit code {exitcode}; a negative code is the signal that killed it)"
            status = self._settling(lambda: queue.fail(db, job.id, self.id, error, backoff_s=o.retry_backoff_s), "record the failure")
            log.error("worker %s: job %d: %s -> %s", self.id, job.id, error, status)
            return status or "lost"
        if isinstance(outcome, Succeeded):
            self._settling(lambda: queue.complete(db, job.id, self.id, outcome.result), "record the success")
            log.info("worker %s: job %d succeeded: %s", self.id, job.id, outcome.result)
            return "succeeded"
        if isinstance(outcome, Stopped):
            if reason == "cancel":
                self._settling(lambda: queue.mark_cancelled(db, job.id, self.id, outcome.result), "record the cancellation")
                log.info("worker %s: job %d cancelled (its data kept)", self.id, job.id)
                return "cancelled"
            self._settling(lambda: queue.requeue(db, job.id, self.id), "give the job back")
            log.info("worker %s: job %d %s", self.id, job.id, _stopped_what(job.kind, outcome.result))
            return "queued"
        status = self._settling(lambda: queue.fail(db, job.id, self.id, outcome.error, retry=outcome.retryable,
                                                   backoff_s=o.retry_backoff_s), "record the failure")
        log.error("worker %s: job %d failed (%s): %s", self.id, job.id, status, outcome.error.splitlines()[0])
        return status or "lost"


def _stopped_what(kind: str, result: dict | None) -> str:
    """What a warm stop kept of a job it gave back: a training run's checkpoint, or nothing yet (stopped while
    its demonstrations or DAgger rounds were made: it starts again from scratch); an evaluation's episodes."""
    if kind != "train":
        return "given back to the queue (its finished episodes kept)"
    if result and not result.get("env_steps") and not result.get("model_key"):
        return "given back to the queue before its first checkpoint (stopped while making its demonstrations: it starts again from scratch)"
    return "checkpointed and given back to the queue"
