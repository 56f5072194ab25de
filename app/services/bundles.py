"""Bundles: a study, or some runs, as one file that another service takes in (docs/BUNDLES.md).

A bundle is a gzipped tar:

- ``manifest.json``: ``format`` ("dualarm-bundle"), ``version`` (1), ``bundle_id`` (a UUID: a service takes a
  bundle in once), ``created_at``, ``source`` (host, database backend, package version), ``of`` (``{"study":
  id}`` or ``{"runs": [ids]}``), ``models``, ``counts`` (rows per table), ``files`` (key, size, sha256 each);
- ``records/<table>.jsonl``: the rows (``storage.bundles``), one per line, ``records/study.json`` for a study;
- ``files/<key>``: each file of a finished job that travels (``jobs.artifacts.travels``).

What travels: every finished job with its data; every unfinished job as its request (queued again from the
start where it is imported, or taken in cancelled where the import asks so); of the models, ``needed`` carries those that the evaluations still queued will
read, ``all`` every run's final and best model. An import checks the whole bundle (format, version, checksums,
each job's config against this version's rules, the references between its rows) before it writes anything,
then adds it in one transaction: a bundle that is refused leaves nothing behind.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import importlib.metadata
import io
import json
import shutil
import socket
import tarfile
import tempfile
import uuid
from pathlib import Path, PurePosixPath
from typing import IO, Any

from sqlalchemy import select

from app.services.errors import Conflict, NotFound
from jobs.artifacts import evaluation_model, evaluation_prefix, rekey, run_prefix, travels
from jobs.validation import InvalidInput, validate_evaluation_config, validate_train_config
from jobs.vocabulary import BUNDLE_MODELS, FINISHED, BundleModels, ImportUnfinished
from storage import bundles
from storage.artifacts import LocalArtifactStore
from storage.db import Database
from storage.models import Import, Job, Study, utcnow

FORMAT = "dualarm-bundle"
VERSION = 1
MEDIA_TYPE = "application/gzip"


def _problem(msg: str, value: Any = None) -> InvalidInput:
    return InvalidInput.one(["body"], f"not a bundle this service can import: {msg}", value)


class BundleService:
    def __init__(self, db: Database, store: LocalArtifactStore) -> None:
        self.db, self.store = db, store

    # --- export ----------------------------------------------------------------------------------------

    def export_study(self, study_id: int, models: BundleModels = "needed") -> tuple[Path, str]:
        """Study ``study_id`` as a bundle: (a temporary file the caller deletes, its file name)."""
        with self.db.read() as s:
            if s.get(Study, study_id) is None:
                raise NotFound(f"no study with id {study_id}")
            records = bundles.dump(s, study_id=study_id)
        return self._write(records, {"study": study_id}, models), f"study{study_id}.tar.gz"

    def export_runs(self, run_ids: list[int], models: BundleModels = "needed") -> tuple[Path, str]:
        """Runs ``run_ids`` and every evaluation of them as a bundle."""
        with self.db.read() as s:
            found = set(s.scalars(select(Job.id).where(Job.id.in_(run_ids), Job.kind == "train")))
            missing = [i for i in run_ids if i not in found]
            if missing:
                raise NotFound(f"no run with id {', '.join(map(str, missing))}")
            records = bundles.dump(s, run_ids=run_ids)
        name = f"run{run_ids[0]}.tar.gz" if len(run_ids) == 1 else f"runs{'-'.join(map(str, run_ids))}.tar.gz"
        return self._write(records, {"runs": run_ids}, models), name

    def _models(self, records: bundles.Records, models: BundleModels) -> dict[int, set[str]]:
        """Per finished run, the models that travel: all its final and best models, or those the evaluations
        still queued will read (``jobs.artifacts.evaluation_model``, the worker's choice)."""
        jobs = {j["id"]: j for j in records.jobs}
        done_runs = [i for i, j in jobs.items() if j["kind"] == "train" and j["status"] in FINISHED]
        if models == "all":
            return {i: {"final", "best"} for i in done_runs}
        out: dict[int, set[str]] = {}
        for j in jobs.values():
            if j["kind"] != "evaluate" or j["status"] in FINISHED or j["run_id"] not in done_runs:
                continue
            try:
                which = evaluation_model(j["run_id"], j["config"].get("model", "auto"), self.store.exists)
            except FileNotFoundError:
                continue  # the evaluation fails in the importing service as it would here
            out.setdefault(j["run_id"], set()).add(which)
        return out

    def _write(self, records: bundles.Records, of: dict[str, Any], models: BundleModels) -> Path:
        if models not in BUNDLE_MODELS:
            raise InvalidInput.one(["query", "models"], f"models must be one of {list(BUNDLE_MODELS)} (got {models!r})", models)
        carried = self._models(records, models)
        keys: list[str] = []
        for j in records.jobs:
            if j["status"] not in FINISHED:
                continue
            prefix = run_prefix(j["id"]) if j["kind"] == "train" else evaluation_prefix(j["id"])
            keys += [k for k in self.store.keys(prefix) if travels(k, carried.get(j["id"], ()))]
        kept = set(keys)
        records.artifacts = [a for a in records.artifacts if a["key"] in kept]  # a row never names a file left behind
        files = []
        tmp = tempfile.NamedTemporaryFile(prefix="dualarm-bundle-", suffix=".tar.gz", delete=False)
        try:
            with tarfile.open(fileobj=tmp, mode="w:gz") as tar:
                for key in keys:
                    size, digest = _add_file(tar, self.store.local_path(key), f"files/{key}")
                    files.append({"key": key, "size": size, "sha256": digest})
                for table in bundles.Records.TABLES:
                    _add_bytes(tar, f"records/{table}.jsonl", b"".join(json.dumps(r).encode() + b"\n" for r in getattr(records, table)))
                if records.study is not None:
                    _add_bytes(tar, "records/study.json", json.dumps(records.study).encode())
                manifest = {
                    "format": FORMAT, "version": VERSION, "bundle_id": str(uuid.uuid4()), "created_at": utcnow().isoformat(),
                    "source": {"host": socket.gethostname(), "database": self.db.backend,
                               "dualarm": _package_version()},
                    "of": of, "models": models, "counts": records.counts(), "files": files,
                }
                _add_bytes(tar, "manifest.json", json.dumps(manifest, indent=2).encode())
            tmp.close()
        except BaseException:
            tmp.close()
            Path(tmp.name).unlink(missing_ok=True)
            raise
        return Path(tmp.name)

    # --- import ----------------------------------------------------------------------------------------

    def import_bundle(self, data: IO[bytes], unfinished: ImportUnfinished = "queue") -> dict[str, Any]:
        """Take in the bundle read from ``data``: what was imported (``import_out``). Its unfinished jobs are
        queued again, or taken in cancelled (``unfinished="cancel"``). A 422 naming what is wrong with a bundle
        that cannot be taken in, a 409 for one taken in before; nothing is written then."""
        with tempfile.TemporaryDirectory(prefix="dualarm-import-") as tmpdir:
            root = Path(tmpdir)
            manifest, records = _unpack(data, root)
            summary = {"of": manifest["of"], "models": manifest["models"], "counts": manifest["counts"],
                       "files": len(manifest["files"]), "bytes": sum(f["size"] for f in manifest["files"])}
            written: list[str] = []
            try:
                with self.db.transaction() as s:
                    try:
                        row = bundles.load(s, records, bundle_id=manifest["bundle_id"], source=manifest["source"],
                                           summary=summary, now=utcnow(), unfinished=unfinished)
                    except bundles.AlreadyImported as exc:
                        raise Conflict(f"{exc}: its jobs are {_ids_text(exc.row.job_ids)}") from None
                    except (ValueError, KeyError) as exc:
                        raise _problem(str(exc)) from None
                    jobs = {int(k): v for k, v in row.job_ids.items()}
                    kinds = {j["id"]: j["kind"] for j in records.jobs}
                    runs = {o: n for o, n in jobs.items() if kinds[o] == "train"}
                    evals = {o: n for o, n in jobs.items() if kinds[o] == "evaluate"}
                    for f in manifest["files"]:
                        key = rekey(f["key"], runs, evals)
                        written.append(key)
                        dest = self.store.local_path(key)
                        dest.parent.mkdir(parents=True, exist_ok=True)
                        shutil.copyfile(root / "files" / f["key"], dest)
                    import_id = row.id
            except BaseException:
                for prefix in {"/".join(k.split("/")[:2]) for k in written}:
                    self.store.delete_prefix(prefix)
                raise
        return self.get_import(import_id)

    def get_import(self, import_id: int) -> dict[str, Any]:
        with self.db.read() as s:
            row = s.get(Import, import_id)
            if row is None:
                raise NotFound(f"no import with id {import_id}")
            return import_out(row)

    def list_imports(self, limit: int = 100) -> list[dict[str, Any]]:
        with self.db.read() as s:
            return [import_out(r) for r in s.scalars(select(Import).order_by(Import.id.desc()).limit(limit))]


def import_out(row: Import) -> dict[str, Any]:
    return {"id": row.id, "bundle_id": row.bundle_id, "created_at": row.created_at, "source": row.source,
            "study_id": row.study_id, "job_ids": row.job_ids, "summary": row.summary}


def _ids_text(job_ids: dict[str, int]) -> str:
    return ", ".join(f"{old} -> {new}" for old, new in job_ids.items())


def _package_version() -> str | None:
    try:
        return importlib.metadata.version("dualarm")
    except importlib.metadata.PackageNotFoundError:
        return None


def _add_bytes(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode = len(data), int(dt.datetime.now().timestamp()), 0o644
    tar.addfile(info, io.BytesIO(data))


class _Hashing:
    """A file read through: what tar copies is hashed on the way (each carried file read once)."""

    def __init__(self, fh: IO[bytes]) -> None:
        self.fh, self.digest = fh, hashlib.sha256()

    def read(self, n: int = -1) -> bytes:
        chunk = self.fh.read(n)
        self.digest.update(chunk)
        return chunk


def _add_file(tar: tarfile.TarFile, path: Path, name: str) -> tuple[int, str]:
    """Add one file as ``name``; its size and sha256 as written."""
    with open(path, "rb") as fh:
        info = tar.gettarinfo(arcname=name, fileobj=fh)
        reader = _Hashing(fh)
        tar.addfile(info, reader)
    return info.size, reader.digest.hexdigest()


def _unpack(data: IO[bytes], root: Path) -> tuple[dict[str, Any], bundles.Records]:
    """Unpack a bundle under ``root`` and check all of it; its manifest and rows. InvalidInput saying what
    is wrong."""
    _extract(data, root)
    manifest = _read_manifest(root)
    records = _read_records(root, manifest)
    _check_files(root, manifest, records)
    for j in records.jobs:  # each request as this version's rules read it: a bundle of a newer version may not fit
        try:
            (validate_train_config if j["kind"] == "train" else validate_evaluation_config)(j["config"])
        except InvalidInput as exc:
            raise _problem(f"job {j['id']} ({j['kind']}): {exc}", j["config"]) from None
        except (KeyError, TypeError) as exc:
            raise _problem(f"a job row lacks {exc}") from None
    return manifest, records


def _extract(data: IO[bytes], root: Path) -> None:
    try:
        tar = tarfile.open(fileobj=data, mode="r:gz")
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise _problem(f"not a gzipped tar ({type(exc).__name__}: {exc}); a bundle is what GET /api/studies/ID/bundle "
                       "or GET /api/runs/ID/bundle returns") from None
    with tar:
        try:
            members = tar.getmembers()
            for m in members:
                pure = PurePosixPath(m.name)
                if pure.is_absolute() or ".." in pure.parts or not (m.isfile() or m.isdir()):
                    raise _problem(f"member {m.name!r} is not a plain file inside the bundle", m.name)
            tar.extractall(root, filter="data")
        except (tarfile.TarError, OSError, EOFError) as exc:
            raise _problem(f"the archive is cut or damaged ({type(exc).__name__}: {exc})") from None


def _read_manifest(root: Path) -> dict[str, Any]:
    manifest = _read_json(root / "manifest.json", "manifest.json")
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise _problem(f"manifest.json's format must be {FORMAT!r} (got {manifest.get('format') if isinstance(manifest, dict) else manifest!r})")
    if manifest.get("version") != VERSION:
        raise _problem(f"manifest.json's version must be {VERSION}, the one this service reads (got {manifest.get('version')!r})",
                       manifest.get("version"))
    for field in ("bundle_id", "source", "of", "models", "counts", "files"):
        if field not in manifest:
            raise _problem(f"manifest.json has no {field!r}")
    return manifest


def _read_records(root: Path, manifest: dict[str, Any]) -> bundles.Records:
    rows = {}
    for table in bundles.Records.TABLES:
        path = root / "records" / f"{table}.jsonl"
        if not path.is_file():
            raise _problem(f"records/{table}.jsonl is missing")
        try:
            rows[table] = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        except ValueError as exc:
            raise _problem(f"records/{table}.jsonl is not JSON lines ({exc})") from None
        if len(rows[table]) != manifest["counts"].get(table):
            raise _problem(f"records/{table}.jsonl holds {len(rows[table])} rows, the manifest says {manifest['counts'].get(table)}")
    study = root / "records" / "study.json"
    return bundles.Records(study=_read_json(study, "records/study.json") if study.is_file() else None, **rows)


def _check_files(root: Path, manifest: dict[str, Any], records: bundles.Records) -> None:
    """Each file of the manifest is one of a finished job of the bundle, is there, and matches its checksum."""
    done: dict[str, dict[int, int]] = {"train": {}, "evaluate": {}}
    for j in records.jobs:
        if j.get("status") in FINISHED and j.get("kind") in done:
            done[j["kind"]][j["id"]] = j["id"]
    for f in manifest["files"]:
        try:
            rekey(f["key"], done["train"], done["evaluate"])
            if ".." in PurePosixPath(f["key"]).parts:
                raise ValueError(f"{f['key']!r} leaves its folder")
        except (ValueError, TypeError, KeyError) as exc:
            raise _problem(f"a file of the manifest is not one of a finished job of the bundle: {exc}", f.get("key")) from None
        path = root / "files" / f["key"]
        if not path.is_file():
            raise _problem(f"file {f['key']} is in the manifest but not in the bundle", f["key"])
        digest = _sha256(path)
        if digest != f["sha256"]:
            raise _problem(f"file {f['key']} does not match its checksum (sha256 {digest}, manifest {f['sha256']})", f["key"])


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _read_json(path: Path, name: str) -> Any:
    if not path.is_file():
        raise _problem(f"{name} is missing")
    try:
        return json.loads(path.read_text())
    except ValueError as exc:
        raise _problem(f"{name} is not JSON ({exc})") from None
