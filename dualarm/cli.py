"""The ``dualarm`` command: local commands (env-demo, train, worker, workers slurm, serve, replay) and the HTTP client's
(submit, runs, show, eval, sweep, cancel: ``dualarm.client``)."""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from dualarm.run_args import add_run_config_args, run_config_from_args
from app.settings import Settings, get_settings
from jobs.vocabulary import JOB_KINDS


def _env_demo(args: argparse.Namespace) -> int:
    # Imported here: the CLI (and later the API process) must start without loading pybullet.
    import gymnasium as gym

    import envs
    from envs.oracle import InsertionOracle

    if args.episodes < 1:
        print(f"error: --episodes must be >= 1 (got {args.episodes})", file=sys.stderr)
        return 2
    settings = get_settings()
    out_dir = settings.data_dir / "episodes"
    out_dir.mkdir(parents=True, exist_ok=True)
    action_spaces = envs.ACTION_SPACES if args.action_space == "all" else (args.action_space,)
    print(f"env-demo: scripted oracle on {envs.ENV_ID}, clearance {args.clearance_mm} mm, seeds {args.seed}..{args.seed + args.episodes - 1}")
    failures = 0
    for action_space in action_spaces:
        try:
            env = gym.make(envs.ENV_ID, action_space=action_space, clearance_mm=args.clearance_mm, record=True)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        oracle = InsertionOracle(env)
        for episode in range(args.episodes):
            seed = args.seed + episode
            start = time.perf_counter()
            obs, info = env.reset(seed=seed)
            oracle.reset()
            deepest = 0.0
            terminated = truncated = False
            while not (terminated or truncated):
                obs, reward, terminated, truncated, info = env.step(oracle.act())
                deepest = max(deepest, info["penetration_mm"])
            recording = env.unwrapped.recording()
            path = out_dir / f"env-demo_{action_space}_{args.clearance_mm:g}mm_seed{seed}.npz"
            path.write_bytes(recording.to_bytes())
            ok = bool(info["is_success"])
            failures += not ok
            print(
                f"  {action_space:<20} seed {seed:<4} {'inserted' if ok else 'FAILED  '} after {info['step']:>3} steps "
                f"({info['step'] / 60:.2f} s simulated, {time.perf_counter() - start:.1f} s wall), "
                f"deepest penetration {deepest:.3f} mm, goal distance {info['goal_distance_mm']:.1f} mm -> {path}"
            )
        env.close()
    total = len(action_spaces) * args.episodes
    print(f"{total - failures}/{total} insertions succeeded")
    return 0 if failures == 0 else 1


class _EvalPrinter:
    """A metric sink that passes points on and prints every evaluation (readable logs of background runs)."""

    def __init__(self, inner) -> None:
        self.inner = inner

    def write(self, points) -> None:
        self.inner.write(points)
        by_name = {p.name: p for p in points}
        p = by_name.get("eval/success_rate")
        if p is not None:
            grads = int(by_name["train/gradient_steps"].value) if "train/gradient_steps" in by_name else 0
            length = by_name["eval/mean_episode_length"].value if "eval/mean_episode_length" in by_name else float("nan")
            print(
                f"  epoch {p.epoch:>6}  env steps {p.env_steps:>8}  gradient steps {grads:>8}  "
                f"wall {p.wall_time_s / 60:7.1f} min  eval success {p.value:.2f}  mean length {length:.0f}",
                flush=True,
            )

    def flush(self) -> None:
        self.inner.flush()

    def discard_after(self, env_steps: int) -> None:
        self.inner.discard_after(env_steps)


def _stop_on_signals() -> dict[str, bool]:
    """Ctrl-C or SIGTERM: ``["requested"]`` turns true, and training stops at the next env step with a checkpoint
    (resume with --resume); a second one interrupts at once."""
    stop = {"requested": False}

    def request_stop(signum, frame):
        if stop["requested"]:
            raise KeyboardInterrupt
        stop["requested"] = True
        print(f"\n{signal.Signals(signum).name}: stopping at the next step with a checkpoint (again to abort)", flush=True)

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    return stop


def _train(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from jobs.config import TrainConfig, run_name

    try:
        config = TrainConfig(**run_config_from_args(args))
    except (ValidationError, ValueError) as exc:
        print(f"error: invalid training config:\n{exc}", file=sys.stderr)
        return 2
    if config.init_from_run is not None:
        print(f"error: init_from_run={config.init_from_run}: a fine-tune starts from a run of the service (a worker "
              "finds its model): queue it with dualarm submit", file=sys.stderr)
        return 2
    from worker.training.train import train  # imports torch and SB3: only now

    settings = get_settings()
    name = run_name(config.model_dump(mode="json"))  # the service's name for the same config
    run_dir = args.run_dir or settings.data_dir / "runs" / name
    preset = config.resolved_preset()
    budget = preset.budget
    print(f"train: {name} -> {run_dir}")
    print(f"  budget: {budget.total_timesteps} env steps" if budget.total_timesteps else f"  budget: {budget.epochs} epochs")

    from jobs.artifacts import RunLayout
    from worker.training.sinks import JsonlFileSink

    stop = _stop_on_signals()
    try:
        result = train(
            config,
            Path(run_dir),
            sink=_EvalPrinter(JsonlFileSink(RunLayout(Path(run_dir)).metrics)),
            stop_requested=lambda: stop["requested"],
            resume=args.resume,
            progress_bar=not args.no_progress,
            device=args.device,
            torch_threads=args.torch_threads,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if result.stopped:
        print(f"stopped at {result.env_steps} env steps with a checkpoint; continue with: --run-dir {run_dir} --resume")
        return 0
    print(
        f"done: {result.env_steps} env steps, {result.epochs} epochs, {result.gradient_steps} gradient steps, "
        f"{result.wall_time_s / 60:.1f} min; best eval physical success {result.best_success_rate:.2f}, "
        f"final {result.final_success_rate}; model: {result.model_path}"
    )
    return 0


def _worker(args: argparse.Namespace) -> int:
    import logging

    from worker.loop import Worker, WorkerOptions

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)
    settings = get_settings()
    try:
        options = WorkerOptions(
            database_url=settings.resolved_database_url,
            artifacts_dir=settings.resolved_artifacts_dir,
            lease_s=settings.lease_s,
            heartbeat_s=settings.heartbeat_s,
            poll_s=settings.poll_s,
            retry_backoff_s=settings.retry_backoff_s,
            device=settings.device,
            torch_threads=settings.torch_threads,
            kinds=tuple(args.kind) if args.kind else None,
            max_jobs=args.max_jobs,
            exit_when_idle=args.exit_when_idle,
            idle_exit_s=args.idle_exit_s,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import SQLAlchemyError

    from dualarm.supervision import watch_supervisor

    worker = Worker(options)
    worker.install_signal_handlers()
    watch_supervisor(lambda: worker.cold_stop("the dualarm serve that started this worker is gone"))
    try:
        return worker.run()
    except (OSError, SQLAlchemyError) as exc:  # a database that is away, a read-only or full data disk
        where = make_url(settings.resolved_database_url).render_as_string(hide_password=True)
        print(f"error: the database at {where} cannot be used: {type(exc).__name__}: {exc} (check DUALARM_DATA_DIR "
              "or DUALARM_DATABASE_URL)", file=sys.stderr)
        return 2


def _workers_slurm(args: argparse.Namespace) -> int:
    from dualarm.slurm import SlurmError, SlurmWorkers, batch_script, submit

    settings = get_settings()
    try:
        request = SlurmWorkers(
            count=args.count, database_url=settings.resolved_database_url, artifacts_dir=settings.resolved_artifacts_dir,
            log_dir=(args.log_dir or settings.data_dir / "slurm").resolve(), time=args.time, partition=args.partition,
            account=args.account, cpus_per_task=args.cpus_per_task, gpus=args.gpus, mem=args.mem,
            idle_exit_s=args.idle_exit_s, signal_lead_s=args.signal_lead_s, local_database=args.local_database,
        )
        if args.dry_run:
            print(batch_script(request), end="")
            return 0
        array, tasks = submit(request)
    except SlurmError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"submitted {len(tasks)} Slurm worker job(s), array {array}: {' '.join(tasks)} (output: {request.log_dir})")
    return 0


def _serve(args: argparse.Namespace) -> int:
    from dualarm.serve import serve

    from pydantic import ValidationError

    given = {k: v for k, v in (("port", args.port), ("workers", args.workers), ("host", args.host)) if v is not None}
    try:
        settings = Settings(**given)  # the options override DUALARM_*, validated alike
    except ValidationError as exc:
        print(f"error: invalid settings:\n{exc}", file=sys.stderr)
        return 2
    return serve(settings)


def _replay(args: argparse.Namespace) -> int:
    import logging
    import threading

    from dualarm.replay_server import ReplayServer
    from app.services import Services
    from storage.artifacts import LocalArtifactStore
    from storage.db import Database

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)
    settings = get_settings()
    port = args.port if args.port is not None else settings.viser_port
    db = Database(settings.resolved_database_url)
    services = Services(db, LocalArtifactStore(settings.resolved_artifacts_dir), max_sweep_runs=settings.max_sweep_runs,
                        worker_alive_s=settings.lease_s)
    from dualarm.supervision import PortInUse, watch_supervisor

    try:
        server = ReplayServer(services, host=args.host or settings.host, port=port)
    except PortInUse as exc:
        print(f"error: {exc}", file=sys.stderr)
        db.dispose()
        return 2
    print(f"replay: viser on http://{args.host or settings.host}:{server.port}/ (Ctrl-C stops it)", flush=True)
    done = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: done.set())
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    watch_supervisor(done.set)
    done.wait()
    server.stop()
    db.dispose()
    return 0


def _add_workers_slurm(sub) -> None:
    """``dualarm workers slurm``."""
    wks = sub.add_parser("workers", help="start workers elsewhere: on a Slurm cluster")
    wks_sub = wks.add_subparsers(dest="where", required=True)
    sl = wks_sub.add_parser(
        "slurm",
        help="submit N `dualarm worker` jobs (a Slurm job array) against this service's PostgreSQL database",
        description="Writes one sbatch script, a job array of --count tasks, each a `dualarm worker` against "
        "DUALARM_DATABASE_URL (PostgreSQL: every node must reach it) and DUALARM_ARTIFACTS_DIR (a directory "
        "every node mounts), and submits it; prints the Slurm job ids. Each worker exits once the queue has been "
        "idle for --idle-exit-s; SIGTERM (scancel --signal=TERM, preemption, --signal-lead-s before the time "
        "limit) is a warm stop: its job checkpoints and is resumed by another worker.",
    )
    sl.add_argument("--count", type=int, required=True, help="workers (array tasks) to submit")
    sl.add_argument("--partition", help="Slurm partition (default: the cluster's)")
    sl.add_argument("--time", default="04:00:00", help="each worker's time limit, Slurm's form (default 04:00:00)")
    sl.add_argument("--cpus-per-task", type=int, default=1, help="CPUs per worker, also its torch threads (default 1)")
    sl.add_argument("--gpus", type=int, default=0, help="GPUs per worker; > 0 sets its device to cuda (default 0)")
    sl.add_argument("--mem", help="memory per worker, e.g. 8G (default: the cluster's)")
    sl.add_argument("--account", help="Slurm account to charge")
    sl.add_argument("--idle-exit-s", type=float, default=300.0, help="a worker exits after this long with nothing to claim (default 300)")
    sl.add_argument("--signal-lead-s", type=int, default=120,
                    help="SIGTERM this many seconds before the time limit, for a warm stop (default 120)")
    sl.add_argument("--log-dir", type=Path, help="the workers' Slurm output files (default $DUALARM_DATA_DIR/slurm; on a shared disk)")
    sl.add_argument("--dry-run", action="store_true", help="print the batch script and submit nothing")
    sl.add_argument("--local-database", action="store_true",
                    help="allow a database on this machine's own address: the cluster is this machine alone (scripts/slurm_local.sh)")
    sl.set_defaults(func=_workers_slurm)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dualarm", description="Dual-arm peg-in-hole with SAC + HER: an experiment service.")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("env-demo", help="run the scripted oracle on the environment and print each outcome")
    demo.add_argument("--action-space", default="all", help="joint_position | cartesian_impedance | variable_impedance | all")
    demo.add_argument("--clearance-mm", type=float, default=0.5, help="hole minus peg diameter, mm, in (0, 10]")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--episodes", type=int, default=2, help="episodes per action space")
    demo.set_defaults(func=_env_demo)

    tr = sub.add_parser("train", help="train one SAC + HER run locally (metrics, checkpoints, model under a run directory)")
    add_run_config_args(tr)
    tr.add_argument("--run-dir", type=Path, help="default: $DUALARM_DATA_DIR/runs/<the run's name>, e.g. joint_position-2mm-fast-seed0")
    tr.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its latest checkpoint")
    tr.add_argument("--device", default="auto", help="auto | cpu | cuda")
    tr.add_argument("--torch-threads", type=int, default=1, help="torch threads (1 was fastest per process on 2 cores)")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar (for logs)")
    tr.set_defaults(func=_train)

    wk = sub.add_parser(
        "worker",
        help="consume the job queue (settings from DUALARM_*: database, artifacts, lease, device, torch threads)",
        description="Claims queued jobs and runs each in a child process. SIGTERM/Ctrl-C once: the current job "
        "checkpoints and goes back to the queue; twice: it is killed (and resumes from its last checkpoint).",
    )
    wk.add_argument("--kind", action="append", choices=JOB_KINDS, help="take only these job kinds (repeatable)")
    wk.add_argument("--max-jobs", type=int, help="exit after this many jobs")
    wk.add_argument("--exit-when-idle", action="store_true", help="exit when nothing is claimable (drain the queue)")
    wk.add_argument("--idle-exit-s", type=float, help="exit once nothing has been claimable for this many seconds")
    wk.set_defaults(func=_worker)

    _add_workers_slurm(sub)

    sv = sub.add_parser("serve", help="the whole service: migrations, the REST API and UI, embedded workers (DUALARM_*)")
    sv.add_argument("--host", help="default DUALARM_HOST (127.0.0.1)")
    sv.add_argument("--port", type=int, help="default DUALARM_PORT (8000)")
    sv.add_argument("--workers", type=int, help="embedded worker processes, default DUALARM_WORKERS (1); 0 for none")
    sv.set_defaults(func=_serve)

    rp = sub.add_parser("replay", help="the live 3D replay server (viser): pick run, evaluation, episode; play")
    rp.add_argument("--host", help="default DUALARM_HOST (127.0.0.1)")
    rp.add_argument("--port", type=int, help="default DUALARM_VISER_PORT (8080)")
    rp.set_defaults(func=_replay)

    from dualarm.client import add_client_commands

    add_client_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
