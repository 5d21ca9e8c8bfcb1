"""The results read API (`regime.results`): what the store holds, as typed objects.

Tables, figures and reports read stored results only through this module, never with SQL:
cells with their episodes (`load_cells`), per-step traces (`read_traces`), open-loop scores
(`read_openloop`), runs (`load_runs`) and benchmarks (`load_benchmarks`; observability
benches typed and matched to a domain entry under today's code: `load_observability`,
`match_observability`). The write side is core/store.py; a `StoredCell` is a cell as read
back, not the `Cell` a matrix expands to.

Scope of `load_cells`: by default the cells of every matrix's current definition (the cells
its latest run expanded, with the episodes that definition asks for; core/store.py), or one
matrix's; superseded cells only when asked. A cell that several matrices define appears
under each. A failed cell is left out: its stored episodes are a biased subset.

One row, one configuration: a row pools the seeds of one configuration only. Where cells of
one condition share a label but not a configuration (possible with superseded cells), each
configuration is its own row, the label followed by its configuration tag ("gru #1a2b3c4").
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sqlite_utils

from regime.core import traces as trace_codec
from regime.core.detection import Detection, score_episode
from regime.core.matrix import config_tag
from regime.core.registry import PluginError
from regime.core.tables import EmptyResult
from regime.core.traces import Trace

# Control conditions of the paper (Sec. "Baselines"), recognised by the role their detector
# declares (Detector.role), stored with each cell.
ORACLE = "oracle"
NO_DETECTION = "no-detection"
PRIVILEGED_MARK = "†"
PRIVILEGED_NOTE = "† privileged: receives ground truth at step time."


def _loads(text: str | None, default: Any) -> Any:
    """A JSON column, with `default` for NULL or JSON null."""
    if text is None:
        return default
    value = json.loads(text)
    return default if value is None else value


# ----------------------------------------------------------------------------- cells


@dataclass
class StoredEpisode:
    """One stored test episode of a cell, with its metric values."""

    idx: int
    seed: int  # the cell's seed (the stratum), not the derived episode seed
    transition: str
    switch_time: int
    change_times: list[int]
    horizon: int
    warmup: int
    alarms: list[int]
    metrics: dict[str, float] = field(default_factory=dict)
    run_id: int | None = None  # the run that wrote it (provenance)

    def detection(self, tolerance: int) -> Detection:
        return score_episode(
            self.alarms, self.switch_time, self.horizon, tolerance, self.warmup, self.change_times
        )


@dataclass
class StoredCell:
    """A stored cell as one matrix defines it, with the episodes that definition asks for."""

    hash: str
    matrix: str
    domain: str
    domain_label: str
    detector: str
    detector_label: str
    seed: int
    spec: dict[str, Any]
    privileged: bool
    params: int | None
    role: str = "method"  # Detector.role: "method", "oracle" or "no-detection"
    config: str = ""  # configuration tag (core/matrix/expansion.py config_tag)
    current: bool = True  # False: superseded (no matrix's latest run defines it)
    adapts: bool = True  # False: its adapter never changes the ego's strategy (open loop)
    variant: str = ""  # the tag shown after the label where one label has several configs
    condition: str = ""  # the domain label, made unique across horizons
    threshold: float | None = None  # calibrated alarm threshold (None: never calibrated)
    warmup: int = 0  # steps before an alarm may count, as calibrated
    episodes: list[StoredEpisode] = field(default_factory=list)

    @property
    def protocol(self) -> str:
        return str(self.spec.get("domain", {}).get("protocol", ""))

    @property
    def horizon(self) -> int:
        return int(self.spec.get("domain", {}).get("horizon", 0) or 0)

    @property
    def method(self) -> str:
        """The row label: the detector's label, marked when it is privileged, and followed by
        its configuration tag where the label alone names several configurations."""
        mark = PRIVILEGED_MARK if self.privileged and self.role != ORACLE else ""
        return self.detector_label + mark + (f" #{self.variant}" if self.variant else "")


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


def load_cells(db: sqlite_utils.Database, matrix: str | None = None,
               superseded: bool = False) -> list[StoredCell]:
    """Every cell of the scope (see the module docstring) with at least one episode, one
    per defining matrix, in matrix then storage order, episodes attached. EmptyResult when
    there is none."""
    if "cells" not in db.table_names():
        raise EmptyResult("no results stored yet (run `regime run MATRIX.yaml`)")
    rows = {row["hash"]: row for row in db.query(
        "select * from cells where coalesce(status, '') != 'failed' order by rowid")}
    order = {h: i for i, h in enumerate(rows)}
    first_run = {r[0]: r[1] for r in db.execute("select matrix, min(id) from runs group by matrix")}
    members = memberships(db, superseded)
    if superseded:  # cells no run records (written by hand) count as superseded ones
        defined = {m.cell_hash for m in members}
        members += [Membership(row["matrix"] or "", h, 0, False)
                    for h, row in rows.items() if h not in defined]
    members = [m for m in members if m.cell_hash in rows and (matrix is None or m.matrix == matrix)]
    members.sort(key=lambda m: (first_run.get(m.matrix, 0), m.matrix, order[m.cell_hash]))
    episodes = _episodes(db, {m.cell_hash: int(rows[m.cell_hash]["seed"]) for m in members})
    out = []
    for m in members:
        row = rows[m.cell_hash]
        spec = _loads(row["spec"], {})
        kept = [e for e in episodes.get(m.cell_hash, []) if not m.episodes or e.idx < m.episodes]
        if not kept:
            continue
        out.append(StoredCell(
            hash=row["hash"],
            matrix=m.matrix,
            domain=row["domain"],
            domain_label=row["domain_label"] or row["domain"],
            detector=row["detector"],
            detector_label=row["detector_label"] or row["detector"],
            seed=int(row["seed"]),
            spec=spec,
            privileged=bool(row["privileged"]),
            params=row["params"],
            role=row.get("role") or "method",
            config=row.get("config") or config_tag(spec),
            current=m.current,
            adapts=row.get("adapts") is None or bool(row["adapts"]),
            threshold=None if row["threshold"] is None else float(row["threshold"]),
            warmup=int(row["warmup"] or 0),
            episodes=kept,
        ))
    if not out:
        scope = f" for matrix {matrix!r}" if matrix else ""
        kind = "stored" if superseded else "current"
        raise EmptyResult(f"no {kind} episodes{scope}" + ("" if superseded else
                          " (superseded cells are shown with --all)"))
    _name_conditions(out)
    _tag_variants(out)
    return out


def _episodes(db: sqlite_utils.Database, seeds: dict[str, int]
              ) -> dict[str, list[StoredEpisode]]:
    """Stored episodes with their metrics, per cell (`seeds`: cell hash -> its seed)."""
    metrics: dict[tuple[str, int], dict[str, float]] = {}
    for row in db.query("select cell_hash, idx, name, value from episode_metrics"):
        if row["cell_hash"] in seeds and row["value"] is not None:
            metrics.setdefault((row["cell_hash"], row["idx"]), {})[row["name"]] = row["value"]
    out: dict[str, list[StoredEpisode]] = {}
    for row in db.query("select * from episodes order by cell_hash, idx"):
        if row["cell_hash"] not in seeds:
            continue
        out.setdefault(row["cell_hash"], []).append(StoredEpisode(
            idx=int(row["idx"]),
            seed=seeds[row["cell_hash"]],  # the stratum: the cell's seed
            transition=row["transition"],
            switch_time=int(row["switch_time"]),
            change_times=[int(c) for c in _loads(row["change_times"], [row["switch_time"]])],
            horizon=int(row["horizon"]),
            warmup=int(row["warmup"] or 0),
            alarms=[int(a) for a in _loads(row["alarms"], [])],
            metrics=metrics.get((row["cell_hash"], row["idx"]), {}),
            run_id=row["run_id"],
        ))
    return out


def _name_conditions(cells: list[StoredCell]) -> None:
    """Each cell's condition: its domain label, plus the horizon and protocol where the label
    alone is ambiguous, prefixed by the matrix where several matrices share the label."""
    variants: dict[str, set[tuple[int, str]]] = {}
    matrices: dict[str, set[str]] = {}
    for c in cells:
        variants.setdefault(c.domain_label, set()).add((c.horizon, c.protocol))
        matrices.setdefault(c.domain_label, set()).add(c.matrix)
    for c in cells:
        shown = variants[c.domain_label]
        parts = [c.domain_label]
        if len({h for h, _ in shown}) > 1:
            parts.append(f"H={c.horizon}")
        if len({p for _, p in shown}) > 1:
            parts.append(c.protocol)
        c.condition = " ".join(parts)
        if len(matrices[c.domain_label]) > 1:  # never pool different matrices silently
            c.condition = f"{c.matrix}: {c.condition}"


def _tag_variants(cells: list[StoredCell]) -> None:
    """Where one label has several configurations in a condition, each shows its tag."""
    configs: dict[tuple[str, str], set[str]] = {}
    for c in cells:
        configs.setdefault((c.condition, c.detector_label), set()).add(c.config)
    for c in cells:
        c.variant = c.config if len(configs[(c.condition, c.detector_label)]) > 1 else ""


# ----------------------------------------------------------------------------- traces, scores


def read_traces(db: sqlite_utils.Database, cells: Iterable[str] | None = None
                ) -> Iterator[Trace]:
    """Decoded traces, ordered by cell and episode; only those of `cells` when given."""
    if "traces" not in db.table_names():
        return
    wanted = None if cells is None else set(cells)
    for row in db.execute("select cell_hash, idx, layout, data from traces "
                          "order by cell_hash, idx"):
        if wanted is None or row[0] in wanted:
            yield trace_codec.decode(row[0], row[1], row[2], row[3])


@dataclass(frozen=True)
class OpenLoopScores:
    """A cell's stored open-loop scores, episodes in index order."""

    idx: list[int]
    scores: np.ndarray  # (N, H)
    switch_times: list[int]
    change_times: list[list[int]]
    transitions: list[str]


def read_openloop(db: sqlite_utils.Database, cells: Iterable[str]) -> dict[str, OpenLoopScores]:
    """The open-loop scores of `cells` (hashes) that have any, by cell hash."""
    if "openloop" not in db.table_names():
        return {}
    wanted = set(cells)
    found: dict[str, list[tuple]] = {}
    for row in db.execute("select cell_hash, idx, transition, switch_time, change_times, "
                          "scores from openloop order by cell_hash, idx"):
        if row[0] in wanted:
            found.setdefault(row[0], []).append(row[1:])
    out = {}
    for cell_hash, rows in found.items():
        out[cell_hash] = OpenLoopScores(
            idx=[int(r[0]) for r in rows],
            scores=np.stack([np.frombuffer(r[4], dtype="<f4") for r in rows]).astype(float),
            switch_times=[int(r[2]) for r in rows],
            change_times=[[int(c) for c in json.loads(r[3])] for r in rows],
            transitions=[str(r[1]) for r in rows],
        )
    return out


# ----------------------------------------------------------------------------- runs, benchmarks


@dataclass(frozen=True)
class Run:
    """One `regime run` (or reproduce) of a matrix, with the tree it ran on."""

    id: int
    matrix: str | None
    command: str | None
    status: str | None
    git_commit: str | None
    git_dirty: bool | None  # None: not recorded
    git_diff_hash: str | None
    spec: dict[str, Any] | None  # the matrix as validated for this run (None: not stored)


def load_runs(db: sqlite_utils.Database) -> list[Run]:
    """Every stored run, oldest first."""
    if "runs" not in db.table_names():
        return []
    return [Run(id=int(r["id"]), matrix=r["matrix"], command=r["command"], status=r["status"],
                git_commit=r["git_commit"],
                git_dirty=None if r["git_dirty"] is None else bool(r["git_dirty"]),
                git_diff_hash=r.get("git_diff_hash"),
                spec=None if r["matrix_json"] is None else json.loads(r["matrix_json"]))
            for r in db.query("select * from runs order by id")]


@dataclass(frozen=True)
class Benchmark:
    """One stored benchmark figure (e.g. a detector's per-step latency in one mode)."""

    id: int
    kind: str
    name: str
    mode: str | None
    params: int | None
    mean_ms: float | None
    p99_ms: float | None
    host: str | None
    matrix: str | None  # the matrix it was run for (None: none in particular)
    git_commit: str | None
    git_dirty: bool
    figures: dict[str, Any]  # everything the benchmark reported


def load_benchmarks(db: sqlite_utils.Database, kind: str | None = None) -> list[Benchmark]:
    """Stored benchmarks (of `kind` when given), oldest first."""
    if "benchmarks" not in db.table_names():
        return []
    where, args = ("where kind = ? ", [kind]) if kind is not None else ("", [])
    return [Benchmark(id=int(r["id"]), kind=r["kind"], name=r["name"], mode=r["mode"],
                      params=r["params"], mean_ms=r["mean_ms"], p99_ms=r["p99_ms"],
                      host=r["host"], matrix=r.get("matrix"), git_commit=r.get("git_commit"),
                      git_dirty=bool(r.get("git_dirty")), figures=_loads(r["figures"], {}))
            for r in db.query(f"select * from benchmarks {where}order by id", args)]


@dataclass(frozen=True)
class ObservabilityBench:
    """A stored `regime bench observability` of one resolved domain spec on one cell seed,
    with what it measured (core/benchmarks/observability.py `identity`; None in a row
    stored before benches recorded it)."""

    id: int
    label: str  # the domain label (a matrix entry's key)
    protocol: str | None
    seed: int | None
    episodes: int
    spec: dict[str, Any] | None  # the resolved domain spec it played
    domain_hash: str | None
    episode_key: str | None
    code: dict[str, Any] | None  # environment and partner code identities
    bench_version: int | None  # the bench's own version (what it computes)
    matrix: str | None
    figures: dict[str, Any]  # everything the bench reported


def load_observability(db: sqlite_utils.Database) -> list[ObservabilityBench]:
    """Stored observability benches, oldest first."""
    out = []
    for b in load_benchmarks(db, "observability"):
        f = b.figures
        out.append(ObservabilityBench(
            id=b.id, label=b.name, protocol=b.mode, seed=f.get("seed"),
            episodes=int(f.get("episodes") or 0), spec=f.get("spec"),
            domain_hash=f.get("domain_hash"), episode_key=f.get("episode_key"),
            code=f.get("code"), bench_version=f.get("bench_version"), matrix=b.matrix,
            figures=f))
    return out


@dataclass(frozen=True)
class ObservabilityMatch:
    """The stored bench that measured a domain's very episodes under today's code; without
    one, why none is shown (`problem`, a clause) and the newest stored bench of its label
    (`stale`), if any."""

    bench: ObservabilityBench | None
    stale: ObservabilityBench | None = None
    problem: str | None = None


def match_observability(benches: Iterable[ObservabilityBench], registry: Any,
                        domain: dict[str, Any], seeds: Iterable[int]) -> ObservabilityMatch:
    """The newest bench of `domain` (a resolved domain spec, as a cell's spec holds it) on
    one of `seeds` whose domain hash, episode key and environment and partner code identity
    are what today's code (`registry`) gives it; else why the newest of its label is stale."""
    from regime.core.benchmarks.observability import identity

    seeds = sorted(set(seeds))
    try:
        today = {s: identity(registry, domain, s) for s in seeds}
    except (KeyError, TypeError, PluginError) as exc:  # not a resolved spec, or unregistered
        return ObservabilityMatch(None, problem="today's code does not resolve its domain "
                                  f"spec ({type(exc).__name__}: {exc})")
    if not today:
        return ObservabilityMatch(None, problem="the matrix has no seeds")
    keys = {t["episode_key"]: s for s, t in today.items()}
    want = next(iter(today.values()))
    benches = list(benches)
    for b in reversed(benches):
        if (b.domain_hash == want["domain_hash"] and b.episode_key in keys
                and b.code == want["code"] and b.bench_version == want["bench_version"]):
            return ObservabilityMatch(b)
    same = [b for b in benches if b.label == domain.get("label")]
    if not same:
        return ObservabilityMatch(None, problem="none is stored")
    return ObservabilityMatch(None, same[-1],
                              f"the stored one is stale ({_stale(same[-1], want, seeds)})")


def _stale(bench: ObservabilityBench, want: dict[str, Any], seeds: list[int]) -> str:
    """Why a bench of the same label does not describe the domain today (one clause)."""
    if bench.domain_hash is None or bench.code is None:
        return "it records no domain hash or code identity"
    if bench.domain_hash != want["domain_hash"]:
        spec, now = bench.spec or {}, want["spec"]
        diff = [f"{k} {_short(spec.get(k))}, today {_short(now.get(k))}"
                for k in sorted(set(spec) | set(now)) if spec.get(k) != now.get(k)]
        return "it measured another domain spec" + (f": {'; '.join(diff)}" if diff else "")
    if bench.code != want["code"]:
        return f"it ran other code: {_code_diff(bench.code, want['code'])}"
    if bench.bench_version != want["bench_version"]:
        return (f"it measured with bench version {bench.bench_version}, today "
                f"{want['bench_version']}")
    return f"seed {bench.seed} is not one of the matrix's seeds {seeds}"


def _short(value: Any) -> str:
    text = json.dumps(value, sort_keys=True, default=str)
    return text if len(text) <= 40 else text[:37] + "..."


def _code_diff(then: dict[str, Any], now: dict[str, Any]) -> str:
    parts = []
    pairs = [("environment", then.get("environment"), now.get("environment"))]
    names = sorted(set(then.get("partners") or {}) | set(now.get("partners") or {}))
    pairs += [(f"partner {p}", (then.get("partners") or {}).get(p),
               (now.get("partners") or {}).get(p)) for p in names]
    for what, a, b in pairs:
        if a == b:
            continue
        a, b = a or {}, b or {}
        fields = [f"{k} {a.get(k)}, today {b.get(k)}" for k in ("code_version", "dist", "version")
                  if a.get(k) != b.get(k)]
        parts.append(f"{what} {', '.join(fields) or 'absent'}")
    return "; ".join(parts)


# ----------------------------------------------------------------------------- notes


def provenance_notes(db: sqlite_utils.Database, cells: Iterable[StoredCell]) -> list[str]:
    """Footnotes for shown episodes that no clean commit produced: written by a run whose
    tracked files differed from its commit (with that diff's hash), or that recorded none."""
    per_run: dict[int | None, set[tuple[str, int]]] = {}
    for c in cells:
        for e in c.episodes:
            per_run.setdefault(e.run_id, set()).add((c.hash, e.idx))
    total = len(set().union(*per_run.values())) if per_run else 0
    runs = {r.id: r for r in load_runs(db)}
    trees: dict[tuple[str, str], list[int]] = {}  # (commit, diff hash) -> runs
    dirty = unknown = 0
    for run_id, episodes in sorted(per_run.items(), key=lambda kv: kv[0] or 0):
        run = runs.get(run_id)
        if run is None or not run.git_commit:
            unknown += len(episodes)
        elif run.git_dirty:
            dirty += len(episodes)
            tree = (run.git_commit[:7], (run.git_diff_hash or "unrecorded")[:10])
            trees.setdefault(tree, []).append(run_id)
    notes = []
    if dirty:
        where = "; ".join(f"run{'s' if len(ids) > 1 else ''} {', '.join(map(str, ids))}: "
                          f"{commit} + diff {diff}" for (commit, diff), ids in trees.items())
        notes.append(f"‡ Dirty tree: {dirty} of {total} episodes come from uncommitted changes "
                     f"to tracked files ({where}).")
    if unknown:
        notes.append(f"‡ {unknown} of {total} episodes come from runs that recorded no git "
                     "commit.")
    return notes


def superseded_notes(cells: Iterable[StoredCell]) -> list[str]:
    """A footnote naming the shown configurations that are superseded (only with --all)."""
    stale = dict.fromkeys(c.method for c in cells if not c.current)
    if not stale:
        return []
    return [f"Superseded configurations (no matrix's latest run defines them): "
            f"{', '.join(stale)}."]


__all__ = [
    "NO_DETECTION",
    "ORACLE",
    "PRIVILEGED_MARK",
    "PRIVILEGED_NOTE",
    "Benchmark",
    "Membership",
    "ObservabilityBench",
    "ObservabilityMatch",
    "OpenLoopScores",
    "Run",
    "StoredCell",
    "StoredEpisode",
    "Trace",
    "load_benchmarks",
    "load_cells",
    "load_observability",
    "load_runs",
    "match_observability",
    "memberships",
    "provenance_notes",
    "read_openloop",
    "read_traces",
    "superseded_notes",
]
