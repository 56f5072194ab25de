"""The artifact store: files of jobs (models, checkpoints, replay buffers, recordings) under string keys.

The local store keeps them in a directory (``$DUALARM_DATA_DIR/artifacts`` by default).
Several machines share it by mounting that directory on all of them. Keys are relative POSIX paths such as
``runs/12/model.zip`` (the layout of a job's files: ``jobs.artifacts``); a key that would leave the store
(``..``, absolute) is refused.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path, PurePosixPath
from typing import BinaryIO


class LocalArtifactStore:
    def __init__(self, root: Path) -> None:
        self.root = Path(root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)

    def _path(self, key: str) -> Path:
        pure = PurePosixPath(key)
        if not key or pure.is_absolute() or ".." in pure.parts:
            raise ValueError(f"artifact key must be a relative path inside the store (got {key!r})")
        return self.root.joinpath(*pure.parts)

    def put_bytes(self, key: str, data: bytes) -> int:
        path = self._path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")  # unique: writers may race
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, path)  # readers never see half a file
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return len(data)

    def get_bytes(self, key: str) -> bytes:
        return self._path(key).read_bytes()

    def open(self, key: str) -> BinaryIO:
        return open(self._path(key), "rb")

    def exists(self, key: str) -> bool:
        return self._path(key).is_file()

    def size(self, key: str) -> int:
        return self._path(key).stat().st_size

    def keys(self, prefix: str) -> list[str]:
        """The keys of the files under ``prefix`` (a folder), sorted; none if it does not exist. Files being
        written (``.part``) are not listed."""
        path = self._path(prefix)
        if not path.is_dir():
            return []
        return sorted(self.key_of(p) for p in path.rglob("*") if p.is_file() and not p.name.endswith(".part"))

    def delete_prefix(self, prefix: str) -> None:
        path = self._path(prefix)
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()

    def workdir(self, prefix: str) -> Path:
        path = self._path(prefix)
        path.mkdir(parents=True, exist_ok=True)
        return path

    def local_path(self, key: str) -> Path:
        """The file of ``key`` on this machine's filesystem (for serving it)."""
        return self._path(key)

    def key_of(self, path: Path) -> str:
        """The key of a file inside the store (e.g. one a job wrote into its ``workdir``)."""
        return Path(path).resolve().relative_to(self.root).as_posix()

