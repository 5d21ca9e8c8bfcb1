"""The numbers behind the dynamics figure (paper Sec. "Internal dynamics"): a table of what the
paper quotes from it, from the same traced episodes aligned on t_s (plots.dynamics_series).

Each figure is a statistic of the mean over traced episodes of a series at tau = t - t_s
(docs/metrics.md, "Internal dynamics"); the optional 95% CI resamples those episodes with
replacement within each seed (regime.core.stats.stratified_bootstrap) and recomputes it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import sqlite_utils

from regime import Column, EmptyResult, Stat, Table, results, stats

from . import plots

BASELINE = (-20, 0)  # tau range of the pre-switch baseline, t_s - 20 .. t_s - 1
SPIKE = (0, 11)  # tau range searched for the peak of ||b_t - b_{t-1}||
OVERSHOOT = (0, plots.SETTLED[0])  # tau range searched for the belief change's maximum
ERROR_TAU = 1  # the paper's "prediction error increases 2.3x at t_s + 1"
DECAYED = 0.1  # "decayed": back within this share of the spike's excess over the baseline


def _mean_over(curve: np.ndarray, taus: np.ndarray, span: tuple[int, int]) -> float:
    part = curve[(taus >= span[0]) & (taus < span[1])]
    part = part[np.isfinite(part)]
    return float(part.mean()) if len(part) else float("nan")


def _peak(curve: np.ndarray, taus: np.ndarray, span: tuple[int, int]) -> tuple[float, int]:
    inside = (taus >= span[0]) & (taus < span[1]) & np.isfinite(curve)
    if not inside.any():
        return float("nan"), 0
    i = int(np.flatnonzero(inside)[np.argmax(curve[inside])])
    return float(curve[i]), int(taus[i])


def _ratio(a: float, b: float) -> float:
    return a / b if np.isfinite(a) and np.isfinite(b) and b > 0 else float("nan")


def delta_level(curve, taus):
    return _mean_over(curve, taus, plots.WINDOW)


def delta_range(curve, taus):
    """(max - min) / mean of the mean Delta_t over the window: 0 for a constant step."""
    finite = curve[np.isfinite(curve)]
    level = float(np.mean(finite)) if len(finite) else float("nan")
    return _ratio(float(np.ptp(finite)), level) if len(finite) else float("nan")


def baseline(curve, taus):
    """The pre-switch level the spike and the error jump are measured against."""
    return _mean_over(curve, taus, BASELINE)


def update_peak(curve, taus):
    return _peak(curve, taus, SPIKE)[0]


def spike_ratio(curve, taus):
    return _ratio(update_peak(curve, taus), baseline(curve, taus))


def peak_tau(curve, taus):
    value, tau = _peak(curve, taus, SPIKE)
    return float(tau) if np.isfinite(value) else float("nan")


def decay_steps(curve, taus):
    """Steps from the peak until the mean update is back within DECAYED of its excess over
    the baseline; NaN when it never is inside the window."""
    base = baseline(curve, taus)
    peak, tau = _peak(curve, taus, SPIKE)
    if not (np.isfinite(base) and np.isfinite(peak)):
        return float("nan")
    after = (taus > tau) & np.isfinite(curve) & (curve <= base + DECAYED * (peak - base))
    return float(taus[np.flatnonzero(after)[0]] - tau) if after.any() else float("nan")


def overshoot(curve, taus):
    return _peak(curve, taus, OVERSHOOT)[0]


def error_ratio(curve, taus):
    at = curve[taus == ERROR_TAU]
    return _ratio(float(at[0]) if len(at) else float("nan"), baseline(curve, taus))


# column -> (series, statistic of the mean curve, digits)
FIGURES: dict[str, tuple[str, Callable[[np.ndarray, np.ndarray], float], int]] = {
    "Δ_t": ("delta", delta_level, 3),
    "Δ_t range": ("delta", delta_range, 3),
    "Update baseline": ("update", baseline, 6),
    "Update peak": ("update", update_peak, 6),
    "Spike ×": ("update", spike_ratio, 1),
    "Peak τ": ("update", peak_tau, 0),
    "Decay": ("update", decay_steps, 0),
    "Overshoot": ("change", overshoot, 2),
    "Pred. error ×": ("error", error_ratio, 2),
}


def figure(series: list[tuple], statistic, ci: bool) -> Stat | None:
    """The statistic of the mean curve over episodes, with its bootstrap CI over episodes."""
    taus, stack = plots.aligned_stack(series, plots.WINDOW)
    if stack is None or not np.isfinite(stack).any():
        return None
    finite = np.isfinite(stack)
    filled = np.where(finite, stack, 0.0)

    def of(rows: np.ndarray) -> float:
        counts = finite[rows].sum(axis=0)  # steps no episode reaches stay NaN
        curve = np.divide(filled[rows].sum(axis=0), counts, out=np.full(len(taus), np.nan),
                          where=counts > 0)
        return statistic(curve, taus)

    value = of(np.arange(len(stack)))
    if not np.isfinite(value):
        return None
    if not ci:
        return Stat(value)
    seeds = [s for _, _, s in series]
    interval = stats.stratified_bootstrap(
        np.arange(len(stack)), seeds, lambda idx, _: of(idx.astype(int))
    )
    return Stat(value, None, interval.low, interval.high)


def dynamics(db: sqlite_utils.Database, tolerance: int = 3, ci: bool = False,
             matrix: str | None = None, superseded: bool = False) -> Table:
    """Delta_t, the spike of ||b_t - b_{t-1}|| at the switch, belief overshoot and the
    prediction-error jump, per method, from traced episodes."""
    series = plots.dynamics_series(db, results.load_cells(db, matrix, superseded))
    rows = []
    for condition, methods in series.items():
        for method, kinds in methods.items():
            row = {"Domain": condition, "Method": method,
                   "Episodes": max(len(v) for v in kinds.values())}
            for column, (kind, statistic, _) in FIGURES.items():
                row[column] = figure(kinds[kind], statistic, ci)
            if any(row[c] is not None for c in FIGURES):
                rows.append(row)
    if not rows:
        raise EmptyResult("no traced episodes with detector internals or beliefs")
    cols = [Column("Domain", align="l")] if len(series) > 1 else []
    cols += [Column("Method", align="l")]
    cols += [Column(name, digits=digits) for name, (_, _, digits) in FIGURES.items()]
    cols += [Column("Episodes", digits=0)]
    return Table(
        title="Internal dynamics around the switch (traced episodes)",
        columns=cols,
        rows=rows,
        label="fig:dynamics",
        notes=[f"Mean over traced episodes at tau = t - t_s. Δ_t: mean over tau in "
               f"[{plots.WINDOW[0]}, {plots.WINDOW[1]}), range = (max - min) / mean. Update = "
               f"‖b_t − b_(t−1)‖: baseline = mean over tau in [{BASELINE[0]}, {BASELINE[1]}), "
               f"peak = max over [{SPIKE[0]}, {SPIKE[1]}) at Peak τ, Decay = steps until within "
               f"{DECAYED:.0%} of the excess. Overshoot = max belief change (settled = 1) over "
               f"[{OVERSHOOT[0]}, {OVERSHOOT[1]}). Pred. error × = e at tau = {ERROR_TAU} / "
               "its baseline."],
    )
