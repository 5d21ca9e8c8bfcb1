"""The results store: one SQLite file, plain tables and JSON text columns (datasette-ready).

Schema changes live only in MIGRATIONS below (sqlite-utils Migrations, idempotent). One
process writes (the runner's parent); each episode with its metrics and traces is one
transaction, and primary keys make a re-run of the same cell and episode a no-op.

Each run records the cells its matrix expanded (`run_cells`). A cell is *current* when the
latest run of some matrix (the highest `runs.id` of that matrix name that recorded its cells,
whatever its status after that) expanded it, and *superseded* otherwise: its matrix has
since been run with another definition (other params, code versions, detectors...). Tables
show current cells unless asked; `regime prune` deletes superseded ones. Per-step traces
are one binary record per episode (core/traces.py), decoded by `read_traces`.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import sqlite_utils
from sqlite_utils import Migrations
from sqlite_utils.db import NotFoundError

from regime.core import traces as trace_codec

MIGRATIONS = Migrations("regime")


class StoreError(Exception):
    """The database is missing, unreadable or not a regime store."""


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def to_json(value: Any) -> str:
    return json.dumps(value, default=_plain, separators=(",", ":"))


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


LEGACY_ROLES = {"oracle": "oracle", "no-detect": "no-detection"}  # before m002: by plugin name


@MIGRATIONS()
def m002_identity_provenance_traces(db: sqlite_utils.Database) -> None:
    """Which cells each run expanded, configuration tags and table roles, a hash of each
    run's diff, benchmark provenance, and per-step traces as one binary record per episode.
    Old traces are re-encoded (their JSON values were rounded; float32 holds them)."""
    from regime.core.matrix import config_tag

    db["runs"].add_column("git_diff_hash", str)
    db["cells"].add_column("config", str)
    db["cells"].add_column("role", str)
    db["cells"].add_column("adapts", int)
    for row in list(db.query("select hash, detector, spec from cells")):
        spec = json.loads(row["spec"]) if row["spec"] else {}
        db["cells"].update(row["hash"], {"config": config_tag(spec), "adapts": 1,
                                         "role": LEGACY_ROLES.get(row["detector"], "method")})
    db["run_cells"].create(
        {"run_id": int, "cell_hash": str, "episodes": int},
        pk=("run_id", "cell_hash"),
        foreign_keys=[("run_id", "runs", "id"), ("cell_hash", "cells", "hash")],
    )
    db.execute("insert into run_cells (run_id, cell_hash, episodes) "
               "select run_id, hash, episodes from cells where run_id is not null")
    db["run_cells"].create_index(["cell_hash"])
    for column, kind in (("matrix", str), ("git_commit", str), ("git_dirty", int),
                         ("git_diff_hash", str)):
        db["benchmarks"].add_column(column, kind)
    db.execute("drop index if exists idx_episodes_cell_hash")  # the primary key covers it
    # metric values: keyed rows stored once (WITHOUT ROWID), not again in an index
    db.execute("create table episode_metrics_m002 (cell_hash TEXT, idx INTEGER, name TEXT, "
               "value FLOAT, PRIMARY KEY (cell_hash, idx, name), "
               "FOREIGN KEY (cell_hash) REFERENCES cells(hash)) WITHOUT ROWID")
    db.execute("insert into episode_metrics_m002 select cell_hash, idx, name, value "
               "from episode_metrics")
    db.execute("drop table episode_metrics")
    db.execute("alter table episode_metrics_m002 rename to episode_metrics")
    db.execute("alter table traces rename to traces_m001")
    _create_traces(db)
    old = db.execute("select cell_hash, idx, t, partner_type, switch_prob, alarm, type_probs, "
                     "action_pred, partner_action, strategy, signals, internals, embedding "
                     "from traces_m001 order by cell_hash, idx, t")
    episode: list[dict[str, Any]] = []
    for row in old:
        if episode and (row[0], row[1]) != (episode[0]["cell_hash"], episode[0]["idx"]):
            _insert_legacy_trace(db, episode)
            episode = []
        episode.append({
            "cell_hash": row[0], "idx": row[1], "partner_type": row[3],
            "switch_prob": row[4], "alarm": row[5], "type_probs": _loads(row[6]),
            "action_pred": _loads(row[7]), "partner_action": _loads(row[8]),
            "strategy": _loads(row[9]), "signals": _loads(row[10]),
            "internals": _loads(row[11]), "embedding": _loads(row[12]),
        })
    if episode:
        _insert_legacy_trace(db, episode)
    db["traces_m001"].drop()


def _create_traces(db: sqlite_utils.Database) -> None:
    db["traces"].create(
        {"cell_hash": str, "idx": int, "steps": int, "layout": str, "data": bytes},
        pk=("cell_hash", "idx"),
        foreign_keys=[("cell_hash", "cells", "hash")],
    )


def _loads(text: str | None) -> Any:
    return None if text is None else json.loads(text)


def _insert_legacy_trace(db: sqlite_utils.Database, steps: list[dict[str, Any]]) -> None:
    layout, data = trace_codec.encode(steps, keep_embedding=True)
    db["traces"].insert({"cell_hash": steps[0]["cell_hash"], "idx": steps[0]["idx"],
                         "steps": len(steps), "layout": layout, "data": data})


def trace_row(cell_hash: str, idx: int, steps: list[dict[str, Any]],
              keep_embedding: bool = True) -> dict[str, Any]:
    """The `traces` row of one episode's per-step records (core/traces.py: encode)."""
    layout, data = trace_codec.encode(steps, keep_embedding)
    return {"cell_hash": cell_hash, "idx": idx, "steps": len(steps), "layout": layout,
            "data": data}


def read_traces(db: sqlite_utils.Database, cells: Iterable[str] | None = None
                ) -> Iterator[trace_codec.Trace]:
    """Decoded traces, ordered by cell and episode; only those of `cells` when given."""
    if "traces" not in db.table_names():
        return
    wanted = None if cells is None else set(cells)
    for row in db.execute("select cell_hash, idx, layout, data from traces "
                          "order by cell_hash, idx"):
        if wanted is None or row[0] in wanted:
            yield trace_codec.decode(row[0], row[1], row[2], row[3])


@dataclass(frozen=True)
class Membership:
    """A cell as one matrix defines it: the episodes that definition asks for, and whether
    it is the matrix's current definition (its latest run expanded the cell)."""

    matrix: str
    cell_hash: str
    episodes: int
    current: bool


def memberships(db: sqlite_utils.Database, superseded: bool = False) -> list[Membership]:
    """Which matrix defines which cell. Current definitions only, or with `superseded` also
    every earlier run's (episodes: the most any of that matrix's runs asked for)."""
    if "run_cells" not in db.table_names():
        return []
    latest = {r[0]: r[1] for r in db.execute(
        "select r.matrix, max(r.id) from runs r where r.id in (select run_id from run_cells) "
        "group by r.matrix")}
    out: dict[tuple[str, str], Membership] = {}
    rows = db.execute("select r.matrix, rc.run_id, rc.cell_hash, rc.episodes from run_cells rc "
                      "join runs r on r.id = rc.run_id order by rc.run_id")
    for matrix, run_id, cell_hash, episodes in rows:
        current = latest.get(matrix) == run_id
        if not (current or superseded):
            continue
        before = out.get((matrix, cell_hash))
        if before is not None:
            episodes = max(int(episodes or 0), before.episodes)
            current = current or before.current
        out[(matrix, cell_hash)] = Membership(matrix, cell_hash, int(episodes or 0), current)
    return list(out.values())


FAILED = "failed"  # a cell's status when its preparation or an episode failed


def cell_listing(db: sqlite_utils.Database) -> list[dict[str, Any]]:
    """Every stored cell with the matrices whose latest run defines it, episodes stored and
    asked for, its last run, provenance of the runs that wrote it, and whether it is
    superseded; in storage order."""
    current: dict[str, list[Membership]] = {}
    for m in memberships(db):
        current.setdefault(m.cell_hash, []).append(m)
    stored = dict(db.execute("select cell_hash, count(*) from episodes group by cell_hash")
                  .fetchall())
    runs = {r["id"]: r for r in db.query("select id, git_commit, git_dirty, git_diff_hash "
                                         "from runs")}
    writers: dict[str, set[int]] = {}
    for cell_hash, run_id in db.execute("select distinct cell_hash, run_id from episodes"):
        writers.setdefault(cell_hash, set()).add(run_id)
    out = []
    for row in db.query("select hash, matrix, domain_label, detector_label, config, seed, "
                        "status, episodes, run_id from cells order by rowid"):
        members = current.get(row["hash"], [])
        ids = sorted((writers.get(row["hash"], set()) | {row["run_id"]}) - {None})
        dirty = [i for i in ids if (runs.get(i) or {}).get("git_dirty")]
        last = runs.get(row["run_id"]) or {}
        commit = (last.get("git_commit") or "")[:7] or "no commit"
        out.append({
            **row,
            "matrices": [m.matrix for m in members],
            "episodes": max([m.episodes for m in members] or [row["episodes"] or 0]),
            "episodes_stored": int(stored.get(row["hash"], 0)),
            "superseded": not members,
            "runs": ids,
            "dirty_runs": dirty,
            "diff_hashes": sorted({runs[i]["git_diff_hash"] for i in dirty
                                   if runs[i].get("git_diff_hash")}),
            "provenance": commit + (" +dirty" if dirty else ""),
        })
    return out


def superseded_cells(db: sqlite_utils.Database) -> set[str]:
    """Stored cells that no matrix's latest run expanded."""
    current = {m.cell_hash for m in memberships(db)}
    return {r[0] for r in db.execute("select hash from cells")} - current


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
        elif "cells" not in db.table_names():
            raise StoreError(f"{path}: not a regime results database (no cells table)")
        if create or MIGRATIONS.pending(db):  # an older regime's db is upgraded in place
            try:
                MIGRATIONS.apply(db)
            except Exception as exc:  # any failure: rolled back, reported in one line
                raise StoreError(f"{path}: cannot upgrade to this regime's schema "
                                 f"({type(exc).__name__}: {exc})") from None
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

    def define_cells(self, run_id: int, rows: list[dict[str, Any]], episodes: list[int]) -> None:
        """In one transaction, upsert the cells a run's matrix expanded and record them with
        the episodes asked for: the matrix's current definition (module docstring). A run
        that fails before this supersedes nothing."""
        with self.db.atomic():
            for row in rows:
                self.upsert_cell(row)
            self.db["run_cells"].insert_all(
                {"run_id": run_id, "cell_hash": row["hash"], "episodes": n}
                for row, n in zip(rows, episodes, strict=True)
            )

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

    # ------------------------------------------------------------------ pruning

    def delete_cells(self, hashes: Iterable[str]) -> dict[str, int]:
        """Delete cells with their episodes, metrics, traces and run records, in one
        transaction; returns the rows deleted per table."""
        hashes = list(hashes)
        counts = {}
        with self.db.atomic():
            for table, key in (("traces", "cell_hash"), ("episode_metrics", "cell_hash"),
                               ("episodes", "cell_hash"), ("run_cells", "cell_hash"),
                               ("cells", "hash")):
                total = 0
                for start in range(0, len(hashes), 500):
                    chunk = hashes[start:start + 500]
                    marks = ",".join("?" * len(chunk))
                    total += self.db.execute(
                        f"delete from {table} where {key} in ({marks})", chunk).rowcount
                counts[table] = total
        return counts
