"""The results store: one SQLite file, plain tables and JSON text columns (datasette-ready).

Schema changes live only in MIGRATIONS below (sqlite-utils Migrations, idempotent). One
process writes (the runner's parent); each episode with its metrics and traces is one
transaction, and primary keys make a re-run of the same cell and episode a no-op.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import sqlite_utils
from sqlite_utils import Migrations
from sqlite_utils.db import NotFoundError

MIGRATIONS = Migrations("regime")


class StoreError(Exception):
    """The database is missing, unreadable or not a regime store."""


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def to_json(value: Any) -> str:
    return json.dumps(value, default=_plain, separators=(",", ":"))


def to_json_rounded(value: Any, digits: int) -> str:
    """JSON with floats cut to `digits` significant digits: per-step traces are for figures
    and analysis, and full double precision would make them most of the file."""
    return to_json(_rounded(value, digits))


def _rounded(value: Any, digits: int) -> Any:
    if isinstance(value, np.ndarray | np.generic):
        value = value.tolist()
    if isinstance(value, float):
        return float(f"{value:.{digits}g}")
    if isinstance(value, dict):
        return {k: _rounded(v, digits) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_rounded(v, digits) for v in value]
    return value


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


@MIGRATIONS()
def m001_initial(db: sqlite_utils.Database) -> None:
    db["runs"].create(
        {
            "id": int,
            "matrix": str,
            "matrix_path": str,
            "matrix_json": str,
            "command": str,
            "started_at": str,
            "ended_at": str,
            "status": str,
            "git_commit": str,
            "git_dirty": int,
            "host": str,
            "python": str,
            "versions_json": str,
        },
        pk="id",
    )
    db["cells"].create(
        {
            "hash": str,
            "matrix": str,
            "domain": str,
            "domain_label": str,
            "detector": str,
            "detector_label": str,
            "seed": int,
            "episodes": int,
            "spec": str,
            "threshold": float,
            "warmup": int,
            "params": int,
            "privileged": int,
            "fit_info": str,
            "status": str,
            "run_id": int,
            "updated_at": str,
        },
        pk="hash",
        foreign_keys=[("run_id", "runs", "id")],
    )
    db["episodes"].create(
        {
            "cell_hash": str,
            "idx": int,
            "run_id": int,
            "seed": int,
            "transition": str,
            "before_type": str,
            "after_type": str,
            "switch_time": int,
            "change_times": str,
            "schedule": str,
            "horizon": int,
            "warmup": int,
            "threshold": float,
            "alarms": str,
            "wall_s": float,
        },
        pk=("cell_hash", "idx"),
        foreign_keys=[("cell_hash", "cells", "hash"), ("run_id", "runs", "id")],
    )
    db["episode_metrics"].create(
        {"cell_hash": str, "idx": int, "name": str, "value": float},
        pk=("cell_hash", "idx", "name"),
        foreign_keys=[("cell_hash", "cells", "hash")],
    )
    db["traces"].create(
        {
            "cell_hash": str,
            "idx": int,
            "t": int,
            "partner_type": str,
            "switch_prob": float,
            "alarm": int,
            "type_probs": str,
            "action_pred": str,
            "partner_action": str,
            "strategy": str,
            "signals": str,
            "internals": str,
            "embedding": str,
        },
        pk=("cell_hash", "idx", "t"),
        foreign_keys=[("cell_hash", "cells", "hash")],
    )
    db["benchmarks"].create(
        {
            "id": int,
            "kind": str,
            "name": str,
            "created_at": str,
            "host": str,
            "params": int,
            "mean_ms": float,
            "p99_ms": float,
            "mode": str,
            "figures": str,
        },
        pk="id",
    )
    db["episodes"].create_index(["cell_hash"])
    db["episode_metrics"].create_index(["name"])


class Store:
    """A migrated regime database."""

    def __init__(self, db: sqlite_utils.Database, path: Path | None = None) -> None:
        self.db = db
        self.path = path

    # ------------------------------------------------------------------ opening

    @classmethod
    def open(cls, path: str | Path, create: bool = True) -> Store:
        """Open (and migrate) a store; with create=False a missing file is a StoreError."""
        path = Path(path)
        if not create and not path.exists():
            raise StoreError(f"{path}: no such database (run `regime run MATRIX.yaml` first)")
        if create:
            path.parent.mkdir(parents=True, exist_ok=True)
        try:
            conn = sqlite3.connect(path, timeout=30)
            conn.execute("PRAGMA busy_timeout = 30000")
            db = sqlite_utils.Database(conn)
            db.execute("select name from sqlite_master limit 1").fetchall()
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{path}: not a SQLite database ({exc})") from None
        store = cls(db, path)
        if create:
            db.enable_wal()
            MIGRATIONS.apply(db)
        elif "cells" not in db.table_names():
            raise StoreError(f"{path}: not a regime results database (no cells table)")
        return store

    @classmethod
    def memory(cls) -> Store:
        db = sqlite_utils.Database(memory=True)
        MIGRATIONS.apply(db)
        return cls(db)

    # ------------------------------------------------------------------ runs

    def start_run(self, **fields: Any) -> int:
        with self.db.atomic():
            table = self.db["runs"]
            table.insert({"started_at": now(), "status": "running", **fields})
            return int(table.last_pk)

    def end_run(self, run_id: int, status: str) -> None:
        with self.db.atomic():
            self.db["runs"].update(run_id, {"ended_at": now(), "status": status})

    # ------------------------------------------------------------------ cells

    def upsert_cell(self, row: dict[str, Any]) -> None:
        """Insert a cell or refresh its mutable fields; its identity (hash) never changes."""
        row = {**row, "updated_at": now()}
        with self.db.atomic():
            self.db["cells"].upsert(row, pk="hash")

    def cell(self, cell_hash: str) -> dict[str, Any] | None:
        try:
            return self.db["cells"].get(cell_hash)
        except NotFoundError:
            return None

    def done_episodes(self, cell_hash: str) -> set[int]:
        rows = self.db.execute("select idx from episodes where cell_hash = ?", [cell_hash])
        return {r[0] for r in rows.fetchall()}

    # ------------------------------------------------------------------ episodes

    def write_episode(
        self,
        episode: dict[str, Any],
        metrics: dict[str, float],
        traces: Iterable[dict[str, Any]] = (),
    ) -> bool:
        """One transaction: the episode row, its metric values and any step traces.

        Returns False (writing nothing) when the episode is already stored.
        """
        key = (episode["cell_hash"], episode["idx"])
        with self.db.atomic():
            exists = self.db.execute(
                "select 1 from episodes where cell_hash = ? and idx = ?", key
            ).fetchone()
            if exists:
                return False
            self.db["episodes"].insert(episode)
            self.db["episode_metrics"].insert_all(
                {"cell_hash": key[0], "idx": key[1], "name": name, "value": float(value)}
                for name, value in metrics.items()
            )
            self.db["traces"].insert_all(traces)
        return True

    # ------------------------------------------------------------------ benchmarks

    def write_benchmarks(self, rows: Iterable[dict[str, Any]]) -> None:
        with self.db.atomic():
            self.db["benchmarks"].insert_all({"created_at": now(), **r} for r in rows)
