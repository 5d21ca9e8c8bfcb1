"""Verified cache files: datasets, checkpoints and planner caches are trusted only when
their bytes match the sha256 that regime wrote beside them (`NAME.sha256`).

A file that is missing its hash, or does not match it (altered, truncated, planted, or from
before regime verified its caches), is recomputed with a CacheWarning; it is never loaded.
The hash is checked on the very bytes that are then parsed, so nothing can swap the file
between the check and the load.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from pathlib import Path


class CacheWarning(UserWarning):
    """A cache file failed verification and is being recomputed."""


def _digest_path(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def _replace(path: Path, data: bytes) -> None:
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_verified(path: Path, data: bytes) -> None:
    """Write `data` and its sha256 beside it, each atomically (data first: a crash in
    between leaves a file that fails verification and is recomputed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    _replace(path, data)
    _replace(_digest_path(path), (hashlib.sha256(data).hexdigest() + "\n").encode())


def read_verified(path: Path) -> bytes | None:
    """The file's bytes when they match the hash regime wrote, else None (a warning says
    why, unless the file simply does not exist yet)."""
    if not path.exists():
        return None
    try:
        data = path.read_bytes()
        expected = _digest_path(path).read_text().strip()
    except FileNotFoundError:
        warnings.warn(f"{path}: no content hash beside it; recomputing it", CacheWarning,
                      stacklevel=2)
        return None
    if hashlib.sha256(data).hexdigest() != expected:
        warnings.warn(f"{path}: content hash mismatch (the file was altered or truncated); "
                      "recomputing it", CacheWarning, stacklevel=2)
        return None
    return data
