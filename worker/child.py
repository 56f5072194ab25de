"""What runs inside a job's child process (spawned, never forked: it opens its own database engine).

The child reports one outcome through its pipe (``jobs.outcomes``): ``Succeeded(result)``, ``Stopped(result)``
(it stopped at the worker's request, having checkpointed), or ``Failed(error, retryable)``. If it dies
without one (a crash, a kill), the worker sees only its exit code. It dies with its worker (Linux parent-death
signal, and a parent check at every stop check), so a killed worker never leaves a job running unowned.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable

from sqlalchemy import select

from jobs.artifacts import RUN_FILES, counters_key, evaluation_model, recording_key, reference_key, run_artifact_key, run_prefix, viser_key
from jobs.outcomes import Failed, Stopped, Succeeded
from jobs.vocabulary import ModelChoice
from storage import results
from storage.artifacts import LocalArtifactStore
from storage.db import Database
from storage.models import EvaluationEpisode, Job
from storage.queue import set_progress


@dataclasses.dataclass(frozen=True)
class ChildArgs:
    job_id: int
    kind: str
    database_url: str
    artifacts_dir: str
    device: str
    torch_threads: int | None
    parent_pid: int


def _die_with_parent() -> None:
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except OSError:
            pass


def child_main(args: ChildArgs, stop_event, conn) -> None:
    """Entry point of the job process (a top-level function: spawn pickles it by name)."""
    _die_with_parent()
    # Ctrl-C in a terminal signals the whole process group: the worker decides, the child ignores it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)

    def stop_requested() -> bool:
        if os.getppid() != args.parent_pid:  # the worker is gone: stop (its lease will lapse)
            return True
        return stop_event.is_set()

    db = None
    try:
        db = Database(args.database_url, migrate=False)
        store = LocalArtifactStore(Path(args.artifacts_dir))
        if args.kind == "train":
            outcome = run_training(db, store, args, stop_requested)
        elif args.kind == "evaluate":
            outcome = run_evaluation(db, store, args, stop_requested)
        else:
            outcome = Failed(f"unknown job kind {args.kind!r}", retryable=False)
    except BaseException as exc:  # noqa: BLE001 - everything a job raises ends as its error
        outcome = Failed(_error_text(exc), retryable=_retryable(exc))
    finally:
        if db is not None:
            db.dispose()
    conn.send(outcome)
    conn.close()


def _error_text(exc: BaseException) -> str:
    """The last line of the traceback first (what went wrong), then the traceback's tail for context."""
    lines = traceback.format_exception(exc)
    last = "".join(traceback.format_exception_only(exc)).strip().splitlines()[-1]
    tail = "".join(lines)[-4000:]
    return f"{last}\n\n{tail}"


def _retryable(exc: BaseException) -> bool:
    from worker.training.train import CheckpointError

    # Bad configs and unreadable checkpoints fail the same way every time: no retry.
    return not isinstance(exc, (CheckpointError, ValueError, FileNotFoundError))


# --- training ----------------------------------------------------------------------------------------


def run_training(db: Database, store: LocalArtifactStore, args: ChildArgs, stop_requested: Callable[[], bool]):
    from worker.db_sink import DatabaseMetricSink
    from jobs.validation import validate_train_config
    from worker.training.train import train

    with db.read() as s:
        job = s.get(Job, args.job_id)
        config = validate_train_config(job.config)
    run_dir = store.workdir(run_prefix(args.job_id))
    init_model = None
    if config.init_from_run is not None:  # a fine-tune: the source's model, which must exist by now
        key = run_artifact_key(config.init_from_run, config.init_from_model)
        if not store.exists(key):
            raise FileNotFoundError(f"init_from_run={config.init_from_run}: run {config.init_from_run} has no "
                                    f"{config.init_from_model} model ({key}); a fine-tune starts once its source has one")
        init_model = store.local_path(key)
    sink = DatabaseMetricSink(db, args.job_id)
    resumed_from = _checkpoint_env_steps(run_dir)
    result = train(
        config, run_dir, sink=sink, stop_requested=stop_requested, resume=True,
        device=args.device, torch_threads=args.torch_threads, on_progress=sink.set_progress, init_model=init_model,
    )
    sink.flush()
    register_run_artifacts(db, store, args.job_id, run_dir, result.env_steps)
    summary: dict[str, Any] = {
        "env_steps": result.env_steps,
        "epochs": result.epochs,
        "gradient_steps": result.gradient_steps,
        "wall_time_s": round(result.wall_time_s, 3),
        "best_success_rate": result.best_success_rate if result.best_success_rate >= 0 else None,
        "final_success_rate": result.final_success_rate,
        "resumed_from_env_steps": resumed_from,
        "model_key": store.key_of(result.model_path) if result.model_path else None,
    }
    with db.transaction() as s:
        set_progress(s, args.job_id, timesteps_done=result.env_steps)
    return Stopped(summary) if result.stopped else Succeeded(summary)


def _checkpoint_env_steps(run_dir: Path) -> int | None:
    path = run_dir / RUN_FILES["counters"]
    if not path.exists():
        return None
    import json

    try:
        return int(json.loads(path.read_text())["env_steps"])
    except (ValueError, KeyError):
        return None  # the training function reports the unreadable checkpoint


def register_run_artifacts(db: Database, store: LocalArtifactStore, job_id: int, run_dir: Path, env_steps: int) -> None:
    files = [(kind, store.key_of(run_dir / rel), (run_dir / rel).stat().st_size)
             for kind, rel in RUN_FILES.items() if (run_dir / rel).is_file()]
    with db.transaction() as s:
        results.register_artifacts(s, job_id, files, env_steps=env_steps)


# --- evaluation --------------------------------------------------------------------------------------


def run_evaluation(db: Database, store: LocalArtifactStore, args: ChildArgs, stop_requested: Callable[[], bool]):
    import torch
    from stable_baselines3 import SAC

    from jobs.validation import validate_evaluation_config, validate_train_config
    from jobs.evaluation import EpisodeResult
    from worker.training.evaluation import evaluate, make_eval_env, summarize
    from worker.training.policy import FastPolicy
    from worker.training.train import resolve_device

    if args.torch_threads is not None:
        torch.set_num_threads(args.torch_threads)
    with db.read() as s:
        job = s.get(Job, args.job_id)
        config = validate_evaluation_config(job.config)
        run = s.get(Job, config.run_id)
        if run is None:
            raise FileNotFoundError(f"training run {config.run_id} no longer exists")
        train_config = validate_train_config(run.config)
        run_result = dict(run.result or {})
        done_rows = s.scalars(select(EvaluationEpisode).where(EvaluationEpisode.job_id == args.job_id)).all()
        done = [EpisodeResult.model_validate(r) for r in done_rows]
    preset = train_config.resolved_preset()
    env = make_eval_env({**train_config.env_options(), "disturbance_n": 0.0, "peg_offset_mm": 0.0}, preset.env.max_episode_steps,
                        config)
    try:
        key = run_artifact_key(config.run_id, evaluation_model(config.run_id, config.model, store.exists))
        with store.open(key) as f:
            model = SAC.load(f, env=env, device=resolve_device(args.device))
        # now, not after the episodes: a running run may write a new best or latest checkpoint meanwhile
        used_model = evaluated_model(store, config.run_id, config.model, key, run_result, model.num_timesteps)
        results_so_far: list[EpisodeResult] = list(done)

        def on_episode(result: EpisodeResult, recording, reference) -> None:
            results_so_far.append(result)
            stored = None
            if recording is not None:
                key = recording_key(args.job_id, result.setting, result.episode)
                if reference is not None:  # first: the report reads it only once the episode is stored
                    store.put_bytes(reference_key(key), reference.to_bytes())
                size = store.put_bytes(key, recording.to_bytes())
                export_replay(store, key, recording)
                meta = {**recording.meta, "evaluation_kind": config.kind, "setting": result.setting,
                        "physical_success": result.physical_success, "max_penetration_mm": result.max_penetration_mm}
                stored = (key, size, recording.n_steps, meta)
            with db.transaction() as s:
                results.record_episode(s, args.job_id, config.run_id, result.model_dump(),
                                       episodes_done=len(results_so_far), recording=stored)

        finished = evaluate(FastPolicy(model), env, config, done=[(r.setting, r.episode) for r in done],
                            on_episode=on_episode, stop_requested=stop_requested)
    finally:
        env.close()
    summary = {"kind": config.kind, "model_key": key, "model": used_model,
               "max_episode_steps": preset.env.max_episode_steps, "settings": summarize(results_so_far, config.kind)}
    return Succeeded(summary) if finished else Stopped(summary)


def evaluated_model(store: LocalArtifactStore, run_id: int, choice: ModelChoice, key: str, run_result: dict,
                    model_env_steps: int, *, counter_reads: int = 5, wait_s: float = 0.05) -> dict:
    """Which model an evaluation used: the checkpoint (``final``, ``latest``, ``best``), its env steps (the loaded
    model's own count, ``model_env_steps``: a running run may have replaced the checkpoint since), its epoch (from
    the run's result for the final model, else from the counters saved with the checkpoint, where they are this
    model's: the counters file is replaced a moment after the model, so a few reads ``wait_s`` apart; None where
    they never match), and ``untrained``: the run had no best model because no evaluation of it ever inserted."""
    used = next((c for c in ("final", "latest", "best") if run_artifact_key(run_id, c) == key), None)
    epoch = None
    if used == "final":
        if run_result.get("env_steps") in (None, model_env_steps):
            epoch = run_result.get("epochs")
    else:
        saved = counters_key(run_id, "best" if used == "best" else "latest")
        for attempt in range(counter_reads):
            counters = json.loads(store.get_bytes(saved)) if store.exists(saved) else {}
            if counters.get("env_steps") == model_env_steps:
                epoch = counters.get("epoch")
                break
            if attempt + 1 < counter_reads:
                time.sleep(wait_s)
    # a finished run without a positive best evaluation never inserted (one of before 2026-12-17 kept its first
    # evaluation's model as "best" even so)
    never = bool(run_result) and not run_result.get("best_success_rate")
    return {"asked": choice, "used": used, "epoch": epoch, "env_steps": model_env_steps,
            "untrained": (choice == "best" and used != "best") or never}


def export_replay(store: LocalArtifactStore, key: str, recording) -> None:
    """The episode's `.viser` replay, made now (seconds for a 400-step episode) so that its link opens at once
    (``app.services.episodes`` serves it from the store). A cache: if it cannot be made, the API makes it on
    the first request instead, and the evaluation goes on."""
    from replay.scene import export_viser

    try:
        store.put_bytes(viser_key(key), export_viser(recording))
    except Exception as exc:  # noqa: BLE001 - e.g. viser missing or a full disk: the recording itself is stored
        print(f"could not make the replay of {key} ({type(exc).__name__}: {exc}); the API will make it when asked", file=sys.stderr)
