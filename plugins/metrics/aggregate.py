"""The grouping and aggregation every built-in table and figure shares, over the cells
`regime.results.load_cells` reads.

Rows: one per method (StoredCell.method), the Oracle's first and the no-detection control's
last (their stored role), the rest in storage order.

Aggregation rule (one for every table): a method's value is the mean over seeds of the
per-seed mean over episodes; "±" is the standard deviation of those per-seed means
(regime.stats.SEED_DDOF), undefined ("–") over one seed; the optional 95% CI is the
seeded bootstrap over episodes stratified by seed (regime.stats.stratified_bootstrap)
of that same statistic.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import sqlite_utils

from regime import (
    OperatingCurve,
    Stat,
    alarm_onsets,
    operating_curve,
    results,
    score_episode,
    stats,
    switch_f1,
)

# ----------------------------------------------------------------------------- grouping


def group(cells: Iterable[results.StoredCell], key: Callable[[results.StoredCell], Any]
          ) -> dict[Any, list[results.StoredCell]]:
    """Cells by key, keys in first-appearance order."""
    out: dict[Any, list[results.StoredCell]] = {}
    for c in cells:
        out.setdefault(key(c), []).append(c)
    return out


def rank(cell: results.StoredCell) -> int:
    """Row block of a method by its role: the Oracle first, no detection last, methods
    between."""
    return 0 if cell.role == results.ORACLE else 2 if cell.role == results.NO_DETECTION else 1


def ordered_methods(cells: Sequence[results.StoredCell]) -> dict[str, list[results.StoredCell]]:
    """Cells per method row, Oracle first and No-Detect last, else in storage order."""
    methods = group(cells, lambda c: c.method)
    return dict(sorted(methods.items(), key=lambda kv: rank(kv[1][0])))


def block_rules(blocks: Sequence[int]) -> tuple[int, ...]:
    """Row indices where the block (rank) changes: where the paper draws a midrule."""
    return tuple(i for i in range(1, len(blocks)) if blocks[i] != blocks[i - 1])


def has_metric(cells: Iterable[results.StoredCell], name: str) -> bool:
    return any(name in e.metrics for c in cells for e in c.episodes)


# ----------------------------------------------------------------------------- aggregation


def per_episode(
    cells: Iterable[results.StoredCell], value: Callable[[results.StoredEpisode], float | None]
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


def metric_stat(cells: Sequence[results.StoredCell], name: str, ci: bool) -> Stat | None:
    return summarise(*per_episode(cells, lambda e: e.metrics.get(name)), ci)


def detection_rates(cells: Iterable[results.StoredCell], tolerance: int) -> dict[int, float]:
    """Hard detection rate per seed (fraction), seeds in sorted order."""
    v, s = per_episode(cells, lambda e: float(e.detection(tolerance).detected))
    return stats.seed_means(v, s)


def transition_detection(cells: Sequence[results.StoredCell], tolerance: int
                         ) -> tuple[list[str], dict[str, dict[str, float]]]:
    """(transitions, {method: {transition: hard detection %}}), pooled over every seed's
    episodes; the no-detection control (it never alarms) is left out. The `heatmap` figure
    and the `transitions` table both read it."""
    transitions = sorted({e.transition for c in cells for e in c.episodes})
    out: dict[str, dict[str, float]] = {}
    for method, mcells in ordered_methods(cells).items():
        if mcells[0].role == results.NO_DETECTION:
            continue
        out[method] = {}
        for tr in transitions:
            hits = [e.detection(tolerance).detected
                    for c in mcells for e in c.episodes if e.transition == tr]
            if hits:
                out[method][tr] = 100 * float(np.mean(hits))
    return transitions, out


def detection_stat(cells: Sequence[results.StoredCell], tolerance: int, ci: bool) -> Stat | None:
    """Hard detection rate in percent."""
    v, s = per_episode(cells, lambda e: float(e.detection(tolerance).detected))
    return summarise(v, s, ci, scale=100.0)


def cell_f1(cell: results.StoredCell, tolerance: int) -> float:
    eps = cell.episodes
    return switch_f1(
        [e.alarms for e in eps], [e.change_times for e in eps], tolerance, [e.warmup for e in eps]
    )["f1"]


def f1_stat(cells: Sequence[results.StoredCell], tolerance: int) -> Stat | None:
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

    cell: results.StoredCell
    curve: OperatingCurve
    calibrated: tuple[float, float]


def openloop(db: sqlite_utils.Database, cells: Sequence[results.StoredCell],
             tolerance: int) -> list[OpenLoop]:
    """The calibrated cells of `cells` with stored open-loop scores, each with its curve
    (docs/metrics.md "Threshold-free detection")."""
    if not cells:
        return []
    scores = results.read_openloop(db, {c.hash for c in cells})
    out = []
    for cell in cells:
        found = scores.get(cell.hash)
        if found is None or cell.threshold is None:
            continue
        threshold, warmup = cell.threshold, cell.warmup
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
