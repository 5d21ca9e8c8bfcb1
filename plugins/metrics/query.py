"""Reading stored results into cells and episodes, and the aggregation every table shares.

Aggregation rule (one for every table): a method's value is the mean over seeds of the
per-seed mean over episodes; "±" is the standard deviation of those per-seed means
(regime.core.stats.SEED_DDOF); the optional 95% CI is the seeded bootstrap over episodes
stratified by seed (regime.core.stats.stratified_bootstrap) of that same statistic.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sqlite_utils

from regime.core import stats
from regime.core.detection import Detection, score_episode, switch_f1
from regime.core.tables import EmptyResult, Stat

# Control conditions of the paper (Sec. "Baselines"), recognised by detector plugin name.
ORACLE = "oracle"
NO_DETECT = "no-detect"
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
        """The row label: the detector's label, marked when it is privileged."""
        mark = PRIVILEGED_MARK if self.privileged and self.detector != ORACLE else ""
        return self.detector_label + mark


def loads(text: str | None, default: Any) -> Any:
    """A JSON column, with `default` for NULL or JSON null."""
    if text is None:
        return default
    value = json.loads(text)
    return default if value is None else value


def load_cells(db: sqlite_utils.Database, matrix: str | None = None) -> list[Cell]:
    """Every cell with at least one stored episode, in storage order, episodes attached."""
    if "cells" not in db.table_names():
        raise EmptyResult("no results stored yet (run `regime run MATRIX.yaml`)")
    # a failed cell's stored episodes are the ones that did not fail: a biased subset
    where, args = "where coalesce(status, '') != 'failed'", []
    if matrix:
        where, args = where + " and matrix = ?", [matrix]
    cells: dict[str, Cell] = {}
    for row in db.query(f"select * from cells {where} order by rowid", args):
        cells[row["hash"]] = Cell(
            hash=row["hash"],
            matrix=row["matrix"] or "",
            domain=row["domain"],
            domain_label=row["domain_label"] or row["domain"],
            detector=row["detector"],
            detector_label=row["detector_label"] or row["detector"],
            seed=int(row["seed"]),
            spec=loads(row["spec"], {}),
            privileged=bool(row["privileged"]),
            params=row["params"],
        )
    metrics: dict[tuple[str, int], dict[str, float]] = {}
    for row in db.query("select cell_hash, idx, name, value from episode_metrics"):
        if row["cell_hash"] in cells and row["value"] is not None:
            metrics.setdefault((row["cell_hash"], row["idx"]), {})[row["name"]] = row["value"]
    for row in db.query("select * from episodes order by cell_hash, idx"):
        cell = cells.get(row["cell_hash"])
        if cell is None:
            continue
        cell.episodes.append(
            Episode(
                idx=int(row["idx"]),
                seed=cell.seed,
                transition=row["transition"],
                switch_time=int(row["switch_time"]),
                change_times=[int(c) for c in loads(row["change_times"], [row["switch_time"]])],
                horizon=int(row["horizon"]),
                warmup=int(row["warmup"] or 0),
                alarms=[int(a) for a in loads(row["alarms"], [])],
                metrics=metrics.get((row["cell_hash"], row["idx"]), {}),
            )
        )
    out = [c for c in cells.values() if c.episodes]
    variants: dict[str, set[tuple[int, str]]] = {}
    matrices: dict[str, set[str]] = {}
    for c in out:
        variants.setdefault(c.domain_label, set()).add((c.horizon, c.protocol))
        matrices.setdefault(c.domain_label, set()).add(c.matrix)
    for c in out:
        c.condition = condition_name(c, variants[c.domain_label])
        if len(matrices[c.domain_label]) > 1:  # never pool different matrices silently
            c.condition = f"{c.matrix}: {c.condition}"
    if not out:
        scope = f" for matrix {matrix!r}" if matrix else ""
        raise EmptyResult(f"no stored episodes{scope}")
    return out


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
    """Row block of a method: Oracle first, No-Detect last, the detectors between."""
    return 0 if cell.detector == ORACLE else 2 if cell.detector == NO_DETECT else 1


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
