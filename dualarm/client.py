"""The CLI's client commands: a thin client of the REST API (stdlib HTTP only).

Server and token from ``--url`` / ``--token`` or ``DUALARM_URL`` (default http://127.0.0.1:8000) /
``DUALARM_API_TOKEN``. Exit codes: 0 ok; 1 the job ended other than succeeded (with ``--wait``); 2 the server
refused the request (the message is its ``detail``); 3 the server could not be reached.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import urllib.error
import urllib.request
import uuid
from pathlib import Path
from typing import Any

from dualarm.run_args import add_run_config_args, run_config_from_args
from jobs.vocabulary import (BUNDLE_MODELS, EVAL_KINDS, FINISHED, IMPORT_UNFINISHED, MODEL_CHOICES, STUDY_ENDED, STUDY_NAMES,
                             JobStatus, StudyStatus)

CREATE_RETRIES = 4


class ApiError(Exception):
    def __init__(self, status: int, detail: Any) -> None:
        super().__init__(f"HTTP {status}: {format_detail(detail)}")
        self.status, self.detail = status, detail


def format_detail(detail: Any) -> str:
    if isinstance(detail, list):
        return "; ".join(f"{'.'.join(str(x) for x in d.get('loc', []))}: {d.get('msg')} (got {d.get('input')!r})" for d in detail)
    return str(detail)


class Client:
    def __init__(self, url: str, token: str | None = None, timeout: float = 30.0) -> None:
        self.url = url.rstrip("/")
        self.token = token
        self.timeout = timeout

    def request(self, method: str, path: str, body: Any = None, headers: dict[str, str] | None = None) -> Any:
        data = json.dumps(body).encode() if body is not None else None
        req = urllib.request.Request(self.url + path, data=data, method=method)
        req.add_header("Accept", "application/json")
        for name, value in (headers or {}).items():
            req.add_header(name, value)
        if data is not None:
            req.add_header("Content-Type", "application/json")
        with self._open(req, self.timeout) as resp:
            raw = resp.read()
        return json.loads(raw) if raw else None

    def get(self, path: str) -> Any:
        return self.request("GET", path)

    def post(self, path: str, body: Any = None) -> Any:
        return self.request("POST", path, body if body is not None else {})

    def _open(self, req: urllib.request.Request, timeout: float):
        """The response to ``req`` (with the token); ApiError with the server's ``detail`` for an error status."""
        if self.token:
            req.add_header("Authorization", f"Bearer {self.token}")
        try:
            return urllib.request.urlopen(req, timeout=timeout)
        except urllib.error.HTTPError as exc:
            raw = exc.read()
            try:
                detail = json.loads(raw).get("detail", raw.decode(errors="replace"))
            except (ValueError, AttributeError):
                detail = raw.decode(errors="replace")
            raise ApiError(exc.code, detail) from None

    def download(self, path: str, out: Path, timeout: float = 600.0) -> int:
        """GET ``path`` into the file ``out`` (written whole or not at all); its size in bytes."""
        part = out.with_name(out.name + ".part")
        try:
            with self._open(urllib.request.Request(self.url + path), timeout) as resp, open(part, "wb") as f:
                size = 0
                for chunk in iter(lambda: resp.read(1 << 20), b""):
                    f.write(chunk)
                    size += len(chunk)
        except BaseException:
            part.unlink(missing_ok=True)
            raise
        part.replace(out)
        return size

    def upload(self, path: str, file: Path, content_type: str, timeout: float = 600.0) -> Any:
        """POST the file ``file`` as the body of ``path``; the JSON answer."""
        with open(file, "rb") as f:
            req = urllib.request.Request(self.url + path, data=f, method="POST")
            req.add_header("Content-Type", content_type)
            req.add_header("Content-Length", str(file.stat().st_size))
            req.add_header("Accept", "application/json")
            with self._open(req, timeout) as resp:
                raw = resp.read()
        return json.loads(raw) if raw else None

    def create(self, path: str, body: Any, retries: int = CREATE_RETRIES) -> Any:
        """POST a create with one ``Idempotency-Key`` for all its tries, retried on a connection error or a 503
        (backoff 0.5, 1, 2, 4 s): a retry whose first try did reach the server creates nothing twice."""
        headers = {"Idempotency-Key": str(uuid.uuid4())}
        for attempt in range(retries + 1):
            try:
                return self.request("POST", path, body, headers)
            except ApiError as exc:
                if exc.status != 503 or attempt == retries:
                    raise
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                if attempt == retries:
                    raise
            time.sleep(0.5 * 2**attempt)


def _client(args) -> Client:
    return Client(args.url or os.environ.get("DUALARM_URL", "http://127.0.0.1:8000"),
                  args.token or os.environ.get("DUALARM_API_TOKEN") or None)


def _wait(client: Client, path: str, label: str, poll_s: float = 2.0) -> dict:
    from tqdm import tqdm

    job = client.get(path)
    with tqdm(total=1000, desc=label, unit="‰", bar_format="{desc} {bar} {percentage:3.0f}% [{elapsed}] {postfix}") as bar:
        while True:
            bar.n = int(1000 * job["progress"])
            rate = job.get("latest_success_rate")
            bar.set_postfix_str(f"{job['status']}" + (f", eval physical success {rate:.2f}" if rate is not None else ""))
            bar.refresh()
            if job["status"] in FINISHED:
                return job
            time.sleep(poll_s)
            job = client.get(path)


def _print_json(obj) -> None:
    print(json.dumps(obj, indent=2))


def cmd_submit(args) -> int:
    client = _client(args)
    body = {**run_config_from_args(args), "priority": args.priority}
    run = client.create("/api/runs", body)
    print(f"run {run['id']} queued: {run['name']}")
    if not args.wait:
        return 0
    run = _wait(client, f"/api/runs/{run['id']}", f"run {run['id']}")
    result = run.get("result") or {}
    print(f"run {run['id']} {run['status']}: final eval physical success {result.get('final_success_rate')}, "
          f"best {result.get('best_success_rate')}, {result.get('env_steps')} env steps"
          + (f"\n{run['error']}" if run.get("error") else ""))
    return 0 if run["status"] == JobStatus.SUCCEEDED else 1


def cmd_runs(args) -> int:
    client = _client(args)
    query = f"?limit={args.limit}&offset={args.offset}&sort={args.sort}" + "".join(f"&status={s}" for s in args.status or [])
    page = client.get(f"/api/runs{query}")
    print(f"{'id':>6}  {'name':<46} {'status':<10} {'progress':>8} {'success':>8}")
    for r in page["items"]:
        rate = r["latest_success_rate"]
        print(f"{r['id']:>6}  {r['name']:<46} {r['status']:<10} {100 * r['progress']:>7.0f}% {'' if rate is None else f'{rate:.2f}':>8}")
    print(f"{len(page['items'])} of {page['total']} runs")
    return 0


def cmd_show(args) -> int:
    _print_json(_client(args).get(f"/api/runs/{args.id}"))
    return 0


def cmd_eval(args) -> int:
    client = _client(args)
    body: dict[str, Any] = {"kind": args.kind, "episodes": args.episodes, "cycles": args.cycles, "seed": args.seed, "record": args.record,
                            "model": args.model, "priority": args.priority}
    if args.settings:
        try:
            body["settings"] = [float(v) for v in args.settings.split(",") if v.strip()]
        except ValueError:
            print(f"error: --settings must be numbers separated by commas (got {args.settings!r})", file=sys.stderr)
            return 2
    ev = client.create(f"/api/runs/{args.id}/evaluations", body)
    print(f"evaluation {ev['id']} of run {args.id} queued ({args.kind})")
    if not args.wait:
        return 0
    ev = _wait(client, f"/api/evaluations/{ev['id']}", f"evaluation {ev['id']}")
    for row in ev.get("summary") or []:
        print(f"  setting {row['setting']:g}: success {row['success_rate']:.2f} over {row['episodes']} episodes")
    return 0 if ev["status"] == JobStatus.SUCCEEDED else 1


def cmd_sweep(args) -> int:
    try:
        body = json.loads(Path(args.file).read_text())
    except (OSError, ValueError) as exc:
        print(f"error: cannot read sweep file {args.file}: {exc}", file=sys.stderr)
        return 2
    sweep = _client(args).create("/api/sweeps", body)
    print(f"sweep {sweep['id']}: {len(sweep['run_ids'])} runs queued: {sweep['run_ids']}")
    return 0


def _parse_set(items: list[str]) -> dict[str, Any]:
    """``a.b=value`` pairs as nested overrides; each value is JSON where it parses (``2``, ``[0, 1]``, ``null``),
    else the string itself."""
    out: dict[str, Any] = {}
    for item in items:
        path, sep, raw = item.partition("=")
        if not sep or not path:
            raise ValueError(f"--set takes key=value, e.g. grid.seed=[0] (got {item!r})")
        try:
            value = json.loads(raw)
        except ValueError:
            value = raw
        node = out
        *parents, leaf = path.split(".")
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value
    return out


def cmd_study(args) -> int:
    client = _client(args)
    try:
        overrides = _parse_set(args.set or [])
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    body = {"study": args.definition, "overrides": overrides, "priority": args.priority, "reuse_runs": args.reuse_runs}
    if args.name:
        body["name"] = args.name
    study = client.create("/api/studies", body)
    states = ", ".join(f"{n} {status}" for status, n in sorted(study["runs"].items()))
    print(f"study {study['id']} ({study['definition']}): {len(study['run_ids'])} runs ({states}), "
          f"{study['evaluations_planned']} evaluations ({len(study['evaluation_ids'])} queued now, the rest as its runs succeed); "
          f"report: /api/studies/{study['id']}/report, "
          f"#/studies/{study['id']} in the UI")
    if not args.wait:
        return 0
    study = _wait_study(client, study["id"])
    report = client.get(f"/api/studies/{study['id']}/report")
    for name, panel in report["panels"].items():
        print(f"  {name:<12} {panel['verdict']:<11} " + " | ".join(f"{c['verdict']}: {c['why']}" for c in panel["claims"]))
    return 0 if study["status"] == StudyStatus.FINISHED and not study["runs"].get(JobStatus.FAILED) else 1


def _wait_study(client: Client, study_id: int, poll_s: float = 5.0) -> dict:
    from tqdm import tqdm

    path = f"/api/studies/{study_id}"
    study = client.get(path)
    with tqdm(total=1000, desc=f"study {study_id}", unit="‰", bar_format="{desc} {bar} {percentage:3.0f}% [{elapsed}] {postfix}") as bar:
        while True:
            bar.n = int(1000 * study["progress"])
            runs_done = sum(v for k, v in study["runs"].items() if k in FINISHED)
            evals_done = sum(v for k, v in study["evaluations"].items() if k in FINISHED)
            bar.set_postfix_str(f"{study['status']}: runs {runs_done}/{len(study['run_ids'])}, "
                                f"evaluations {evals_done}/{study['evaluations_planned']}")
            bar.refresh()
            if study["status"] in STUDY_ENDED:
                return study
            time.sleep(poll_s)
            study = client.get(path)


def cmd_export(args) -> int:
    client = _client(args)
    out = Path(args.out or f"{args.what}{args.id}.tar.gz")
    collection = {"study": "studies", "run": "runs"}[args.what]
    size = client.download(f"/api/{collection}/{args.id}/bundle?models={args.models}", out)
    print(f"{args.what} {args.id} -> {out} ({size / 1e6:.1f} MB; models: {args.models}); take it in elsewhere with: dualarm import {out}")
    return 0


def cmd_import(args) -> int:
    client = _client(args)
    path = Path(args.file)
    if not path.is_file():
        print(f"error: no file {path}", file=sys.stderr)
        return 2
    row = client.upload(f"/api/imports?unfinished={args.unfinished}", path, "application/gzip")
    summary = row["summary"]
    print(f"import {row['id']}: bundle {row['bundle_id']} from {row['source'].get('host')}"
          + (f", study {row['study_id']}" if row["study_id"] is not None else "")
          + f"; jobs (bundle -> here) {', '.join(f'{k} -> {v}' for k, v in row['job_ids'].items())}; "
          f"{summary['files']} files, {summary['bytes'] / 1e6:.1f} MB"
          + (f"; queued again from the start: {', '.join(map(str, summary['requeued']))}" if summary["requeued"] else "")
          + (f"; taken in cancelled: {', '.join(map(str, summary['cancelled']))}" if summary.get("cancelled") else ""))
    return 0


def cmd_cancel(args) -> int:
    run = _client(args).post(f"/api/runs/{args.id}/cancel")
    print(f"run {run['id']}: {run['status']}" + (" (stopping at its next step)" if run["status"] == JobStatus.RUNNING else ""))
    return 0


def _guard(fn):
    def run(args) -> int:
        try:
            return fn(args)
        except ApiError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        except (urllib.error.URLError, ConnectionError, TimeoutError) as exc:
            print(f"error: cannot reach the server at {_client(args).url}: {exc}", file=sys.stderr)
            return 3

    return run


def _add_bundle_commands(sub, common) -> None:
    """``dualarm export`` and ``dualarm import``."""
    p = common(sub.add_parser("export", help="a study or a run, its records and files, as one bundle file (dualarm import takes it in)"))
    p.add_argument("what", choices=["study", "run"])
    p.add_argument("id", type=int)
    p.add_argument("--out", help="the bundle file (default <what><id>.tar.gz)")
    p.add_argument("--models", default="needed", choices=BUNDLE_MODELS,
                   help="needed: the models the evaluations still queued will read (default); all: every run's final and best model")
    p.set_defaults(func=_guard(cmd_export))

    p = common(sub.add_parser("import", help="take in a bundle of dualarm export: its jobs get new ids here; unfinished ones are queued again"))
    p.add_argument("file")
    p.add_argument("--unfinished", default="queue", choices=IMPORT_UNFINISHED,
                   help="the bundle's unfinished jobs: queue them again from the start (default), or cancel them (a bundle "
                        "taken in for its finished runs, e.g. a fine-tune's source: the import starts no work here)")
    p.set_defaults(func=_guard(cmd_import))


def add_client_commands(sub) -> None:
    def common(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
        p.add_argument("--url", help="server URL (default DUALARM_URL or http://127.0.0.1:8000)")
        p.add_argument("--token", help="API token (default DUALARM_API_TOKEN)")
        return p

    p = common(sub.add_parser("submit", help="queue a training run on the server"))
    add_run_config_args(p)
    p.add_argument("--priority", type=int, default=0)
    p.add_argument("--wait", action="store_true", help="show its progress until it ends")
    p.set_defaults(func=_guard(cmd_submit))

    p = common(sub.add_parser("runs", help="list runs"))
    p.add_argument("--status", action="append", choices=[s.value for s in JobStatus])
    p.add_argument("--limit", type=int, default=50)
    p.add_argument("--offset", type=int, default=0)
    p.add_argument("--sort", default="-id")
    p.set_defaults(func=_guard(cmd_runs))

    p = common(sub.add_parser("show", help="one run as JSON"))
    p.add_argument("id", type=int)
    p.set_defaults(func=_guard(cmd_show))

    p = common(sub.add_parser("eval", help="queue an evaluation of a run"))
    p.add_argument("id", type=int, help="the run")
    p.add_argument("--kind", required=True, choices=EVAL_KINDS)
    p.add_argument("--settings", help="comma-separated forces (N) or offsets (mm), e.g. 5,10,20")
    p.add_argument("--episodes", type=int, default=10, help="per setting")
    p.add_argument("--cycles", type=int, default=1, help="test cycles (each setting runs episodes x cycles episodes)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--record", type=int, default=0, help="record the first N episodes of each setting")
    p.add_argument("--model", default="auto", choices=MODEL_CHOICES)
    p.add_argument("--priority", type=int, default=0, help="higher first: e.g. ahead of a study's queued runs")
    p.add_argument("--wait", action="store_true")
    p.set_defaults(func=_guard(cmd_eval))

    p = common(sub.add_parser("sweep", help="queue a sweep from a JSON file ({base, grid, name})"))
    p.add_argument("file")
    p.set_defaults(func=_guard(cmd_sweep))

    p = common(sub.add_parser("study", help="queue a study (its runs now, its evaluations as each run succeeds)"))
    p.add_argument("definition", choices=STUDY_NAMES, help="a built-in study definition (jobs/studies/)")
    p.add_argument("--name", help="a label for the study")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override the definition, e.g. grid.seed=[0] run.total_timesteps=5000 evaluations.transfer=null (repeatable)")
    p.add_argument("--priority", type=int, default=0)
    p.add_argument("--reuse-runs", action="store_true",
                   help="take runs already queued, running or trained with exactly a grid point's config (in no study) "
                        "instead of training them again")
    p.add_argument("--wait", action="store_true", help="show the progress over all its jobs until it ends, then the verdicts")
    p.set_defaults(func=_guard(cmd_study))

    _add_bundle_commands(sub, common)

    p = common(sub.add_parser("cancel", help="cancel a run"))
    p.add_argument("id", type=int)
    p.set_defaults(func=_guard(cmd_cancel))
