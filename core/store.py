"""The results store: one SQLite file, plain tables and JSON text columns (datasette-ready).

Schema changes live only in MIGRATIONS below (sqlite-utils Migrations, idempotent). Every
write is one `BEGIN IMMEDIATE` transaction (an episode with its metrics and traces, a cell, a
run), so concurrent `regime run` processes on one file take turns within the busy timeout
instead of failing; primary keys make a re-run of the same cell and episode a no-op. Each run
records its pid and host, and a writer that opens the file marks the runs of processes that
are gone `interrupted`. Anything wrong with the file itself (not a database, another
application's, a newer regime's, corrupted, read-only, full, locked too long) is a
StoreError with a one-line cause, raised before the file is changed.

Each run records the cells its matrix expanded (`run_cells`). A cell is *current* when the
latest run of some matrix (the highest `runs.id` of that matrix name that recorded its cells,
whatever its status after that) expanded it, and *superseded* otherwise: its matrix has
since been run with another definition (other params, code versions, detectors...). Tables
show current cells unless asked; `regime prune` deletes superseded ones. Per-step traces
are one binary record per episode (core/traces.py). A cell's switch scores on the open-loop
scoring episodes of its (domain, seed) are one `openloop` row per episode. Everything here
is read back through core/results.py (`regime.results`).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sqlite3
from collections.abc import Iterable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import sqlite_utils
from sqlite_utils import Migrations
from sqlite_utils.db import NotFoundError

from regime.core import traces as trace_codec
from regime.core.results import Membership, memberships

MIGRATIONS = Migrations("regime")
DEFAULT_TIMEOUT_S = 30.0  # how long a writer waits for another one ($REGIME_DB_TIMEOUT)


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
    """The first schema. Tables are created in this order, and the indexes last, so that a
    fresh store's schema (its sqlite_master order included) matches one created before this
    migration was split into helpers."""
    _create_runs_and_cells(db)
    _create_episode_tables(db)
    _create_benchmarks(db)
    db["episodes"].create_index(["cell_hash"])
    db["episode_metrics"].create_index(["name"])


def _create_runs_and_cells(db: sqlite_utils.Database) -> None:
    """m001: one row per `regime run` and one per cell it computes."""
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


def _create_episode_tables(db: sqlite_utils.Database) -> None:
    """m001: each cell's episodes, their metrics and their per-step traces (one row per step
    until m002 packs them into one record per episode)."""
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


def _create_benchmarks(db: sqlite_utils.Database) -> None:
    """m001: the figures `regime bench` stores, one row per measurement."""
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


def db_timeout() -> float:
    """Seconds a writer waits for the file's lock: $REGIME_DB_TIMEOUT, else 30."""
    value = os.environ.get("REGIME_DB_TIMEOUT", "")
    try:
        return max(float(value), 0.0) if value else DEFAULT_TIMEOUT_S
    except ValueError:
        return DEFAULT_TIMEOUT_S


def describe_error(
    exc: sqlite3.Error, timeout: float = DEFAULT_TIMEOUT_S, path: Path | None = None
) -> str:
    """A SQLite error as the one-line cause a user can act on."""
    text = str(exc)
    lowered = text.lower()
    if "disk i/o" in lowered and path is not None and _free_bytes(path) < 1 << 20:
        lowered = "full"  # SQLite says I/O error when it cannot even create its -shm file
    if "locked" in lowered or "busy" in lowered:
        return (f"locked by another process for more than {timeout:g} s (another regime run "
                "may be writing; try again, or set REGIME_DB_TIMEOUT to wait longer)")
    if "readonly" in lowered or "read-only" in lowered:
        return "read-only: regime cannot write to it (reading, e.g. `regime table`, works)"
    if "full" in lowered:
        return "disk full: no space left to write to it (nothing was half-written)"
    if "not a database" in lowered:
        return f"not a SQLite database ({text})"
    if "malformed" in lowered or "corrupt" in lowered:
        return f"corrupted ({text}); restore it from a copy"
    if "unable to open" in lowered:
        return "cannot open it (does its folder exist, and may regime write there?)"
    if "disk i/o" in lowered:
        return "disk I/O error while writing it (is the disk full or failing?)"
    return text


class Store:
    """A migrated regime database."""

    def __init__(
        self, db: sqlite_utils.Database, path: Path | None = None,
        timeout: float = DEFAULT_TIMEOUT_S,
    ) -> None:
        self.db = db
        self.path = path
        self.timeout = timeout

    # ------------------------------------------------------------------ opening

    @classmethod
    def open(cls, path: str | Path, create: bool = True, timeout: float | None = None) -> Store:
        """Open a store to write (created and migrated as needed), or with create=False to
        read only: the file is never changed then (an older regime's file is read through
        an upgraded copy in memory), and read-only media work."""
        path = Path(path)
        timeout = db_timeout() if timeout is None else timeout
        if path.exists() and not path.is_file():
            raise StoreError(f"{path}: not a file")
        if not create:
            return cls._reader(path, timeout)
        existed = path.exists()
        if existed and not (os.access(path, os.W_OK) and os.access(path.parent, os.W_OK)):
            raise StoreError(f"{path}: read-only: regime cannot write to it or beside it "
                             "(reading, e.g. `regime table`, works)")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            conn = sqlite3.connect(path, timeout=timeout, isolation_level=None)
        except OSError as exc:
            raise StoreError(f"{path}: cannot create it: {exc.strerror or exc}") from None
        except sqlite3.Error as exc:
            raise StoreError(f"{path}: {describe_error(exc, timeout, path)}") from None
        store = cls(sqlite_utils.Database(conn), path, timeout)
        try:
            store._check_identity()
            if existed and conn.execute("pragma quick_check(1)").fetchone()[0] != "ok":
                raise StoreError(f"{path}: corrupted (SQLite's quick_check fails); restore it "
                                 "from a copy")
            if store.db.journal_mode != "wal":
                conn.execute("pragma journal_mode = wal")
            with store.transaction():
                MIGRATIONS.apply(store.db)
            store._mark_stale_runs()
        except sqlite3.Error as exc:
            raise StoreError(f"{path}: {describe_error(exc, timeout, path)}") from None
        return store

    @classmethod
    def _reader(cls, path: Path, timeout: float) -> Store:
        if not path.exists():
            raise StoreError(f"{path}: no such database (run `regime run MATRIX.yaml` first)")
        uri = f"file:{quote(str(path.resolve()))}?mode=ro"
        try:
            try:
                conn = sqlite3.connect(uri, uri=True, timeout=timeout, isolation_level=None)
                conn.execute("select name from sqlite_master limit 1").fetchall()
            except sqlite3.OperationalError as exc:
                if not any(m in str(exc) for m in ("unable to open", "readonly database")):
                    raise
                # a WAL file on read-only media or in a folder regime may not write to:
                # SQLite cannot create its -shm; read the file as it is, which is exact
                # only when no -wal holds newer transactions
                wal = path.with_name(path.name + "-wal")
                if wal.exists() and wal.stat().st_size > 0:
                    raise StoreError(f"{path}: read-only, and {wal.name} holds transactions "
                                     "not yet in the file; open it once where it is "
                                     "writable") from None
                conn = sqlite3.connect(uri + "&immutable=1", uri=True, isolation_level=None)
            store = cls(sqlite_utils.Database(conn), path, timeout)
            if not store._check_identity():
                raise StoreError(f"{path}: not a regime results database (it is empty)")
            if MIGRATIONS.pending(store.db):  # an older regime's file: read an upgraded copy
                upgraded = sqlite3.connect(":memory:", isolation_level=None)
                conn.backup(upgraded)
                conn.close()
                store = cls(sqlite_utils.Database(upgraded), path, timeout)
                try:
                    with store.transaction():
                        MIGRATIONS.apply(store.db)
                except Exception as exc:  # any failure: reported in one line
                    cause = str(exc).removeprefix(f"{path}: ")
                    raise StoreError(f"{path}: cannot upgrade it to this regime's schema "
                                     f"to read it ({cause})") from None
        except sqlite3.Error as exc:
            raise StoreError(f"{path}: {describe_error(exc, timeout, path)}") from None
        return store

    def _check_identity(self) -> bool:
        """True for a regime store, False for an empty file; StoreError for anything else."""
        try:
            tables = {r[0] for r in self.db.execute(
                "select name from sqlite_master where type = 'table'").fetchall()}
        except sqlite3.DatabaseError as exc:
            raise self._error(exc) from None
        applied = []
        if MIGRATIONS.migrations_table in tables:
            applied = [m.name for m in MIGRATIONS.applied(self.db)]
        if not applied:
            if tables:
                shown = ", ".join(sorted(tables)[:5])
                raise StoreError(f"{self.path}: not a regime results database (it has other "
                                 f"tables: {shown}); regime adds its tables to no other file")
            return False
        known = {m.name for m in MIGRATIONS._migrations}
        unknown = [name for name in applied if name not in known]
        if unknown:
            raise StoreError(f"{self.path}: written by a newer regime (unknown migrations "
                             f"{', '.join(unknown)}); upgrade regime to use it")
        return True

    def _mark_stale_runs(self) -> None:
        """Runs still `running` whose process (on this host) is gone become `interrupted`."""
        host = socket.gethostname()
        rows = self.db.execute(
            "select id, pid, started_at from runs where status = 'running' and host = ? "
            "and pid is not null", [host]).fetchall()
        stale = [run_id for run_id, pid, started in rows if not _alive(pid, started)]
        if stale:
            with self.transaction():
                marks = ",".join("?" * len(stale))
                self.db.execute(
                    f"update runs set status = 'interrupted', ended_at = ? where id in "
                    f"({marks}) and status = 'running'", [now(), *stale])

    @contextlib.contextmanager
    def transaction(self) -> Iterator[None]:
        """One immediate write transaction: it takes the write lock first (waiting up to the
        busy timeout for other writers), so it never fails half-way for a lock."""
        conn = self.db.conn
        try:
            conn.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as exc:
            raise self._error(exc) from None
        try:
            yield
            conn.execute("COMMIT")
        except BaseException as exc:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            # a fault of the file (full, locked, corrupted), not of the rows being written
            if isinstance(exc, sqlite3.OperationalError) or type(exc) is sqlite3.DatabaseError:
                raise self._error(exc) from None
            raise

    def close(self) -> None:
        """Close the connection (SQLite then folds the WAL back into the file)."""
        self.db.conn.close()

    def _error(self, exc: sqlite3.Error) -> StoreError:
        return StoreError(f"{self.path}: {describe_error(exc, self.timeout, self.path)}")

    @classmethod
    def memory(cls) -> Store:
        db = sqlite_utils.Database(sqlite3.connect(":memory:", isolation_level=None))
        store = cls(db)
        with store.transaction():
            MIGRATIONS.apply(db)
        return store

    # ------------------------------------------------------------------ runs

    def start_run(self, **fields: Any) -> int:
        row = {"started_at": now(), "status": "running", "host": socket.gethostname(),
               "pid": os.getpid(), **fields}
        with self.transaction():
            table = self.db["runs"]
            table.insert(row)
            return int(table.last_pk)

    def end_run(self, run_id: int, status: str) -> None:
        with self.transaction():
            self.db["runs"].update(run_id, {"ended_at": now(), "status": status})

    def define_cells(self, run_id: int, rows: list[dict[str, Any]], episodes: list[int]) -> None:
        """In one transaction, upsert the cells a run's matrix expanded and record them with
        the episodes asked for: the matrix's current definition (module docstring). A run
        that fails before this supersedes nothing."""
        with self.transaction():
            for row in rows:
                self.db["cells"].upsert({**row, "updated_at": now()}, pk="hash")
            self.db["run_cells"].insert_all(
                {"run_id": run_id, "cell_hash": row["hash"], "episodes": n}
                for row, n in zip(rows, episodes, strict=True)
            )

    # ------------------------------------------------------------------ cells

    def upsert_cell(self, row: dict[str, Any]) -> None:
        """Insert a cell or refresh its mutable fields; its identity (hash) never changes."""
        row = {**row, "updated_at": now()}
        with self.transaction():
            self.db["cells"].upsert(row, pk="hash")

    def cell(self, cell_hash: str) -> dict[str, Any] | None:
        try:
            return self.db["cells"].get(cell_hash)
        except NotFoundError:
            return None

    def done_episodes(self, cell_hash: str) -> set[int]:
        rows = self.db.execute("select idx from episodes where cell_hash = ?", [cell_hash])
        return {r[0] for r in rows.fetchall()}

    def record_failure(self, row: dict[str, Any]) -> None:
        """A cell's failed stage (fit, calibration, an episode...) with its traceback; the
        cell is marked `failed` in the same transaction."""
        with self.transaction():
            self.db["failures"].insert({"created_at": now(), **row})
            self.db["cells"].update(row["cell_hash"], {"status": "failed", "updated_at": now()})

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
        with self.transaction():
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

    # ------------------------------------------------------------------ open-loop scores

    def done_openloop(self, cell_hash: str) -> set[int]:
        rows = self.db.execute("select idx from openloop where cell_hash = ?", [cell_hash])
        return {r[0] for r in rows.fetchall()}

    def write_openloop(self, rows: Iterable[dict[str, Any]]) -> None:
        """A cell's open-loop scores (`openloop_row`), in one transaction; episodes already
        stored are kept as they are."""
        with self.transaction():
            self.db["openloop"].insert_all(rows, ignore=True)

    # ------------------------------------------------------------------ benchmarks

    def write_benchmarks(self, rows: Iterable[dict[str, Any]]) -> None:
        with self.transaction():
            self.db["benchmarks"].insert_all({"created_at": now(), **r} for r in rows)

    # ------------------------------------------------------------------ pruning

    def delete_cells(self, hashes: Iterable[str]) -> dict[str, int]:
        """Delete cells with their episodes, metrics, traces and run records, in one
        transaction; returns the rows deleted per table."""
        hashes = list(hashes)
        counts = {}
        with self.transaction():
            for table, key in (("traces", "cell_hash"), ("episode_metrics", "cell_hash"),
                               ("episodes", "cell_hash"), ("openloop", "cell_hash"),
                               ("run_cells", "cell_hash"), ("failures", "cell_hash"),
                               ("cells", "hash")):
                total = 0
                for start in range(0, len(hashes), 500):
                    chunk = hashes[start:start + 500]
                    marks = ",".join("?" * len(chunk))
                    total += self.db.execute(
                        f"delete from {table} where {key} in ({marks})", chunk).rowcount
                counts[table] = total
        return counts

def _free_bytes(path: Path) -> int:
    try:
        info = os.statvfs(path.parent)
    except OSError:
        return 1 << 62
    return info.f_bavail * info.f_frsize


def _alive(pid: int, started_at: str | None) -> bool:
    """Whether the process that started a run still runs (a reused pid does not count)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's process: alive
    started = _process_start(pid)
    if started is None or not started_at:
        return True
    try:
        run_started = datetime.fromisoformat(started_at).timestamp()
    except ValueError:
        return True
    return started <= run_started + 2  # a process born after the run began is not its own


def _process_start(pid: int) -> float | None:
    """A process's start time (epoch seconds) from /proc, or None where there is none."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        boot = next(float(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                    if line.startswith("btime "))
        return boot + int(fields[19]) / os.sysconf("SC_CLK_TCK")
    except (OSError, StopIteration, IndexError, ValueError):
        return None


@MIGRATIONS()
def m003_failures_and_run_pids(db: sqlite_utils.Database) -> None:
    """Failed cells keep why (stage, episode, step, one-line cause, traceback); runs keep
    their pid so a writer can tell a stale `running` run from a live one."""
    db["runs"].add_column("pid", int)
    db["failures"].create(
        {
            "id": int,
            "run_id": int,
            "cell_hash": str,
            "stage": str,  # dataset | fit | calibration | episode
            "episode": int,  # validation episode (calibration) or test episode; NULL: none
            "step": int,
            "cause": str,
            "traceback": str,
            "created_at": str,
        },
        pk="id",
        foreign_keys=[("run_id", "runs", "id"), ("cell_hash", "cells", "hash")],
    )
    db["failures"].create_index(["cell_hash"])


@MIGRATIONS()
def m004_openloop_scores(db: sqlite_utils.Database) -> None:
    """Each cell's switch score s_t on the open-loop scoring episodes of its (domain, seed)
    (the threshold-free detection table and figure), one row per episode."""
    db["openloop"].create(
        {
            "cell_hash": str,
            "idx": int,
            "seed": int,  # the episode's simulator seed
            "transition": str,
            "switch_time": int,
            "change_times": str,  # JSON list
            "horizon": int,
            "scores": bytes,  # s_0..s_{H-1}, little-endian float32
        },
        pk=("cell_hash", "idx"),
        foreign_keys=[("cell_hash", "cells", "hash")],
    )


@MIGRATIONS()
def m005_run_overrides(db: sqlite_utils.Database) -> None:
    """Runs keep the `--set PATH=VALUE` overrides applied to their matrix file, as given
    (JSON list); `matrix_json` is the matrix they produced, as validated."""
    db["runs"].add_column("overrides_json", str)


def openloop_row(cell_hash: str, idx: int, seed: int, transition: str, switch_time: int,
                 change_times: list[int], scores: np.ndarray) -> dict[str, Any]:
    """The `openloop` row of one episode's switch scores."""
    return {"cell_hash": cell_hash, "idx": idx, "seed": int(seed), "transition": transition,
            "switch_time": int(switch_time), "change_times": to_json(list(change_times)),
            "horizon": len(scores), "scores": np.asarray(scores, dtype="<f4").tobytes()}
