"""What produced a job's results, recorded on the job at the start of each attempt (``jobs.provenance``).

Read without importing torch (the worker process stays small): library versions from the installed packages'
metadata, the code's version from git where the project runs from a checkout (with ``+dirty`` when its tracked
files differ from the commit), else the installed package's version.
"""

from __future__ import annotations

import functools
import importlib.metadata
import platform
import socket
import subprocess
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent
LIBRARIES = ("torch", "stable-baselines3", "gymnasium", "pybullet", "numpy")


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """``git:<commit>[+dirty]`` in a checkout, else ``dualarm <version>``."""
    try:
        commit = subprocess.run(["git", "-C", str(PROJECT_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(PROJECT_ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
        return f"git:{commit}{'+dirty' if dirty else ''}"
    except (OSError, subprocess.SubprocessError):
        return f"dualarm {_version('dualarm')}"


def _version(package: str) -> str | None:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


def collect(*, device: str, torch_threads: int | None, worker_id: str) -> dict:
    return {
        "code": code_version(),
        "python": platform.python_version(),
        **{name: _version(name) for name in LIBRARIES},
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "device": device,
        "torch_threads": torch_threads,
        "worker": worker_id,
    }
