"""What a run's results come from: the source tree (git), the host, package versions."""

from __future__ import annotations

import hashlib
import importlib.metadata as md
import platform
import socket
import subprocess
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from regime.core.matrix import Matrix
from regime.core.store import to_json


def _git(root: Path, *args: str) -> bytes | None:
    """Output of a git command in `root`, or None without git or a repository."""
    try:
        out = subprocess.run(["git", "-C", str(root), *args], capture_output=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def git_state(root: Path | None = None) -> dict[str, Any]:
    """The source tree results come from (regime's own by default): commit, whether tracked
    files differ from it, and a hash of that difference (`git diff HEAD --binary`; empty when
    clean), so runs from one dirty tree can be told from runs of other edits. Results
    databases (*.db) are outputs, not code: a run writing into a tracked results.db does
    not make the next run dirty."""
    root = root or Path(__file__).resolve().parents[2]
    commit = _git(root, "rev-parse", "HEAD")
    if commit is None:
        return {"git_commit": "", "git_dirty": None, "git_diff_hash": ""}
    diff = _git(root, "diff", "HEAD", "--binary", "--", ".", ":(exclude)*.db") or b""
    return {
        "git_commit": commit.decode().strip(),
        "git_dirty": int(bool(diff)),
        "git_diff_hash": hashlib.sha256(diff).hexdigest()[:16] if diff else "",
    }


def provenance(matrix_path: Path, matrix: Matrix, command: str,
               overrides: Sequence[str] = ()) -> dict[str, Any]:
    """What a run's results come from: the matrix as validated (`overrides` applied) and the
    overrides themselves, the command, the source tree, host and package versions."""
    versions = {}
    for dist in ("regime", "torch", "numpy", "mani-skill", "sapien", "overcooked-ai", "pluggy",
                 "pydantic", "sqlite-utils", "mambapy"):
        try:
            versions[dist] = md.version(dist)
        except md.PackageNotFoundError:
            pass
    for ep in md.entry_points(group="regime"):
        if ep.dist is not None and ep.dist.name not in versions:
            versions[ep.dist.name] = ep.dist.version
    return {
        "matrix": matrix.name,
        "matrix_path": str(matrix_path),
        "matrix_json": to_json(matrix.model_dump(mode="json")),
        "overrides_json": to_json(list(overrides)),
        "command": command,
        **git_state(),
        "host": socket.gethostname(),
        "python": platform.python_version(),
        "versions_json": to_json(versions),
    }
