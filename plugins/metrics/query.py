"""Reading stored results into cells and episodes, and the aggregation every table shares.

Scope: by default the cells of every matrix's current definition (the cells its latest run
expanded, with the episodes that definition asks for; core/store.py), or one matrix's;
superseded cells only when asked. A cell that several matrices define appears under each.

One row, one configuration: a row pools the seeds of one configuration only. Where cells of
one condition share a label but not a configuration (possible with superseded cells), each
configuration is its own row, the label followed by its configuration tag ("gru #1a2b3c4").

Aggregation rule (one for every table): a method's value is the mean over seeds of the
per-seed mean over episodes; "±" is the standard deviation of those per-seed means
(regime.core.stats.SEED_DDOF), undefined ("–") over one seed; the optional 95% CI is the
seeded bootstrap over episodes stratified by seed (regime.core.stats.stratified_bootstrap)
of that same statistic.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sqlite_utils

from regime import (
    Detection,
    EmptyResult,
    Membership,
    OperatingCurve,
    Stat,
    alarm_onsets,
    config_tag,
    memberships,
    operating_curve,
    read_openloop,
    score_episode,
    stats,
    switch_f1,
)

# Control conditions of the paper (Sec. "Baselines"), recognised by the role their detector
# declares (Detector.role), stored with each cell.
ORACLE = "oracle"
NO_DETECTION = "no-detection"
PRIVILEGED_MARK = "†"
PRIVILEGED_NOTE = "† privileged: receives ground truth at step time."


@dataclass
class Episode:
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
class Cell:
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
    episodes: list[Episode] = field(default_factory=list)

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


def loads(text: str | None, default: Any) -> Any:
    """A JSON column, with `default` for NULL or JSON null."""
    if text is None:
        return default
    value = json.loads(text)
    return default if value is None else value


def load_cells(db: sqlite_utils.Database, matrix: str | None = None,
               superseded: bool = False) -> list[Cell]:
    """Every cell of the scope (see the module docstring) with at least one episode, one
    per defining matrix, in matrix then storage order, episodes attached."""
    if "cells" not in db.table_names():
        raise EmptyResult("no results stored yet (run `regime run MATRIX.yaml`)")
    # a failed cell's stored episodes are the ones that did not fail: a biased subset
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
        spec = loads(row["spec"], {})
        kept = [e for e in episodes.get(m.cell_hash, []) if not m.episodes or e.idx < m.episodes]
        if not kept:
            continue
        out.append(Cell(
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


def _episodes(db: sqlite_utils.Database, seeds: dict[str, int]) -> dict[str, list[Episode]]:
    """Stored episodes with their metrics, per cell (`seeds`: cell hash -> its seed)."""
    metrics: dict[tuple[str, int], dict[str, float]] = {}
    for row in db.query("select cell_hash, idx, name, value from episode_metrics"):
        if row["cell_hash"] in seeds and row["value"] is not None:
            metrics.setdefault((row["cell_hash"], row["idx"]), {})[row["name"]] = row["value"]
    out: dict[str, list[Episode]] = {}
    for row in db.query("select * from episodes order by cell_hash, idx"):
        if row["cell_hash"] not in seeds:
            continue
        out.setdefault(row["cell_hash"], []).append(Episode(
            idx=int(row["idx"]),
            seed=seeds[row["cell_hash"]],  # the stratum: the cell's seed
            transition=row["transition"],
            switch_time=int(row["switch_time"]),
            change_times=[int(c) for c in loads(row["change_times"], [row["switch_time"]])],
            horizon=int(row["horizon"]),
            warmup=int(row["warmup"] or 0),
            alarms=[int(a) for a in loads(row["alarms"], [])],
            metrics=metrics.get((row["cell_hash"], row["idx"]), {}),
            run_id=row["run_id"],
        ))
    return out


def _name_conditions(cells: list[Cell]) -> None:
    variants: dict[str, set[tuple[int, str]]] = {}
    matrices: dict[str, set[str]] = {}
    for c in cells:
        variants.setdefault(c.domain_label, set()).add((c.horizon, c.protocol))
        matrices.setdefault(c.domain_label, set()).add(c.matrix)
    for c in cells:
        c.condition = condition_name(c, variants[c.domain_label])
        if len(matrices[c.domain_label]) > 1:  # never pool different matrices silently
            c.condition = f"{c.matrix}: {c.condition}"


def _tag_variants(cells: list[Cell]) -> None:
    """Where one label has several configurations in a condition, each shows its tag."""
    configs: dict[tuple[str, str], set[str]] = {}
    for c in cells:
        configs.setdefault((c.condition, c.detector_label), set()).add(c.config)
    for c in cells:
        c.variant = c.config if len(configs[(c.condition, c.detector_label)]) > 1 else ""


def provenance_notes(db: sqlite_utils.Database, cells: Iterable[Cell]) -> list[str]:
    """Footnotes for shown episodes that no clean commit produced: written by a run whose
    tracked files differed from its commit (with that diff's hash), or that recorded none."""
    per_run: dict[int | None, set[tuple[str, int]]] = {}
    for c in cells:
        for e in c.episodes:
            per_run.setdefault(e.run_id, set()).add((c.hash, e.idx))
    total = len(set().union(*per_run.values())) if per_run else 0
    runs = {r["id"]: r for r in db.query("select * from runs")} if "runs" in db.table_names() \
        else {}
    trees: dict[tuple[str, str], list[int]] = {}  # (commit, diff hash) -> runs
    dirty = unknown = 0
    for run_id, episodes in sorted(per_run.items(), key=lambda kv: kv[0] or 0):
        run = runs.get(run_id)
        if run is None or not run.get("git_commit"):
            unknown += len(episodes)
        elif run.get("git_dirty"):
            dirty += len(episodes)
            tree = (run["git_commit"][:7], (run.get("git_diff_hash") or "unrecorded")[:10])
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


def superseded_notes(cells: Iterable[Cell]) -> list[str]:
    """A footnote naming the shown configurations that are superseded (only with --all)."""
    stale = dict.fromkeys(c.method for c in cells if not c.current)
    if not stale:
        return []
    return [f"Superseded configurations (no matrix's latest run defines them): "
            f"{', '.join(stale)}."]


def condition_name(cell: Cell, variants: set[tuple[int, str]]) -> str:
    """The domain label, plus the horizon and protocol where the label alone is ambiguous."""
    parts = [cell.domain_label]
    if len({h for h, _ in variants}) > 1:
        parts.append(f"H={cell.horizon}")
    if len({p for _, p in variants}) > 1:
        parts.append(cell.protocol)
    return " ".join(parts)


# ----------------------------------------------------------------------------- grouping


def group(cells: Iterable[Cell], key: Callable[[Cell], Any]) -> dict[Any, list[Cell]]:
    """Cells by key, keys in first-appearance order."""
    out: dict[Any, list[Cell]] = {}
    for c in cells:
        out.setdefault(key(c), []).append(c)
    return out


def rank(cell: Cell) -> int:
    """Row block of a method by its role: the Oracle first, no detection last, methods
    between."""
    return 0 if cell.role == ORACLE else 2 if cell.role == NO_DETECTION else 1


def ordered_methods(cells: Sequence[Cell]) -> dict[str, list[Cell]]:
    """Cells per method row, Oracle first and No-Detect last, else in storage order."""
    methods = group(cells, lambda c: c.method)
    return dict(sorted(methods.items(), key=lambda kv: rank(kv[1][0])))


def block_rules(blocks: Sequence[int]) -> tuple[int, ...]:
    """Row indices where the block (rank) changes: where the paper draws a midrule."""
    return tuple(i for i in range(1, len(blocks)) if blocks[i] != blocks[i - 1])


def has_metric(cells: Iterable[Cell], name: str) -> bool:
    return any(name in e.metrics for c in cells for e in c.episodes)


# ----------------------------------------------------------------------------- aggregation


def per_episode(
    cells: Iterable[Cell], value: Callable[[Episode], float | None]
) -> tuple[np.ndarray, np.ndarray]:
    """(values, seeds) over every episode whose value is defined."""
    xs, ss = [], []
    for c in cells:
        for e in c.episodes:
            v = value(e)
            if v is not None and np.isfinite(v):
                xs.append(float(v))
                ss.append(e.seed)
    return np.array(xs, dtype=float), np.array(ss)


def summarise(
    values: np.ndarray, seeds: np.ndarray, ci: bool, scale: float = 1.0, sd: bool = True
) -> Stat | None:
    """Mean over seeds of per-seed means, sd across seeds, optional stratified-bootstrap CI."""
    if len(values) == 0:
        return None
    means = list(stats.seed_means(values, seeds).values())
    out = Stat(
        mean=float(np.mean(means)) * scale,
        sd=stats.spread(means) * scale if sd else None,
    )
    if ci:
        interval = stats.stratified_bootstrap(values, seeds, "mean_of_means")
        out = Stat(out.mean, out.sd, interval.low * scale, interval.high * scale)
    return out


def metric_stat(cells: Sequence[Cell], name: str, ci: bool) -> Stat | None:
    return summarise(*per_episode(cells, lambda e: e.metrics.get(name)), ci)


def detection_rates(cells: Iterable[Cell], tolerance: int) -> dict[int, float]:
    """Hard detection rate per seed (fraction), seeds in sorted order."""
    v, s = per_episode(cells, lambda e: float(e.detection(tolerance).detected))
    return stats.seed_means(v, s)


def transition_detection(cells: Sequence[Cell], tolerance: int
                         ) -> tuple[list[str], dict[str, dict[str, float]]]:
    """(transitions, {method: {transition: hard detection %}}), pooled over every seed's
    episodes; the no-detection control (it never alarms) is left out. The `heatmap` figure
    and the `transitions` table both read it."""
    transitions = sorted({e.transition for c in cells for e in c.episodes})
    out: dict[str, dict[str, float]] = {}
    for method, mcells in ordered_methods(cells).items():
        if mcells[0].role == NO_DETECTION:
            continue
        out[method] = {}
        for tr in transitions:
            hits = [e.detection(tolerance).detected
                    for c in mcells for e in c.episodes if e.transition == tr]
            if hits:
                out[method][tr] = 100 * float(np.mean(hits))
    return transitions, out


def detection_stat(cells: Sequence[Cell], tolerance: int, ci: bool) -> Stat | None:
    """Hard detection rate in percent."""
    v, s = per_episode(cells, lambda e: float(e.detection(tolerance).detected))
    return summarise(v, s, ci, scale=100.0)


def cell_f1(cell: Cell, tolerance: int) -> float:
    eps = cell.episodes
    return switch_f1(
        [e.alarms for e in eps], [e.change_times for e in eps], tolerance, [e.warmup for e in eps]
    )["f1"]


def f1_stat(cells: Sequence[Cell], tolerance: int) -> Stat | None:
    """Open-loop switch F1 pooled over each seed's episodes, then mean and sd over seeds."""
    per_seed = [cell_f1(c, tolerance) for c in cells]
    per_seed = [f for f in per_seed if np.isfinite(f)]
    if not per_seed:
        return None
    return Stat(float(np.mean(per_seed)), stats.spread(per_seed))


# ----------------------------------------------------------------------------- open loop


@dataclass(frozen=True)
class OpenLoop:
    """A cell's threshold-free view on its open-loop scoring episodes: the operating curve at
    +-k, and the operating point of its calibrated threshold (detection rate, FA/ep)."""

    cell: Cell
    curve: OperatingCurve
    calibrated: tuple[float, float]


def openloop(db: sqlite_utils.Database, cells: Sequence[Cell], tolerance: int) -> list[OpenLoop]:
    """The cells of `cells` with stored open-loop scores, each with its curve (docs/metrics.md
    "Threshold-free detection")."""
    if not cells:
        return []
    hashes = sorted({c.hash for c in cells})
    marks = ",".join("?" * len(hashes))
    fitted = {r[0]: (r[1], r[2]) for r in db.execute(
        f"select hash, threshold, warmup from cells where hash in ({marks})", hashes)}
    scores = read_openloop(db, hashes)
    out = []
    for cell in cells:
        found = scores.get(cell.hash)
        if found is None or fitted.get(cell.hash, (None,))[0] is None:
            continue
        threshold, warmup = float(fitted[cell.hash][0]), int(fitted[cell.hash][1] or 0)
        horizon = found.scores.shape[1]
        hits = [score_episode(alarm_onsets(s, threshold, warmup), ts, horizon, tolerance,
                              warmup, ch)
                for s, ts, ch in zip(found.scores, found.switch_times, found.change_times,
                                     strict=True)]
        out.append(OpenLoop(
            cell,
            operating_curve(found.scores, found.switch_times, found.change_times, tolerance,
                            warmup),
            (float(np.mean([h.detected for h in hits])),
             float(np.mean([h.false_alarms for h in hits]))),
        ))
    return out
