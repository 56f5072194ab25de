"""viser's prebuilt client page, found without importing viser (the API process imports it only to export)."""

from __future__ import annotations

import importlib.util
from functools import lru_cache
from pathlib import Path


@lru_cache(maxsize=1)
def viser_client_html() -> bytes:
    """The one self-contained page of viser's client (no external URLs; it works offline)."""
    spec = importlib.util.find_spec("viser")
    if spec is None or spec.origin is None:
        raise RuntimeError("viser is not installed")
    return (Path(spec.origin).parent / "client" / "build" / "index.html").read_bytes()
