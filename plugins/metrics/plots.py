"""The paper's figures from the store: build(db, out_dir, tolerance, matrix, superseded,
formats) -> [paths], PNG and PDF unless `formats` names others (svg).

Cells are chosen as for tables (regime.results.load_cells: the matrices' current definitions,
one matrix's with `matrix`). Episode-level figures (heatmap, crt, teaser) read every episode
in scope; time-resolved ones (adaptation, dynamics) read the per-step traces the runner keeps
for the first episodes of each cell (regime.results.read_traces), aligned on each episode's t_s.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import sqlite_utils

from regime import EmptyResult, results

from . import aggregate as agg
from .episode_metrics import COLLISION_M, entries

# Internals keys read by the dynamics figure (UA-ToM's; paper Sec. "Internal dynamics").
BELIEF_UPDATE_KEYS = ("belief_update", "b_update")  # ||b_t - b_{t-1}||
DELTA_KEYS = ("delta", "Delta")  # the SSM discretisation step Delta_t
BELIEF_KEYS = ("belief", "b")  # the belief state b_t itself
PRED_ERROR_KEYS = ("pred_error",)  # e_t = ||a^c_t prediction - a^c_t||
WINDOW = (-20, 40)  # steps around t_s shown in the time-resolved figures
SETTLED = (20, 40)  # steps after t_s whose mean belief change is "settled" (normalises to 1)
RATE_SMOOTHING = 5  # moving-average width (steps) of the instantaneous collision rate
FORMATS = ("png", "pdf", "svg")  # what a figure can be written as; png and pdf by default


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower() or "all"


def _save(fig: Any, out_dir: Path, stem: str, formats: Sequence[str]) -> list[Path]:
    """The figure in each of `formats`; an SVG is byte-stable (fixed ids, no date) and keeps
    its text as text, so it stays small enough to commit."""
    unknown = sorted(set(formats) - set(FORMATS))
    if unknown or not formats:
        _pyplot().close(fig)
        raise EmptyResult(f"formats: expected some of {', '.join(FORMATS)}; got "
                          f"{', '.join(formats) or 'none'}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    with _pyplot().rc_context({"svg.hashsalt": "regime", "svg.fonttype": "none"}):
        for ext in formats:
            path = out_dir / f"{stem}.{ext}"
            fig.savefig(path, dpi=150, bbox_inches="tight",
                        metadata={"Date": None} if ext == "svg" else None)
            paths.append(path)
    _pyplot().close(fig)
    return paths


def _colors(methods: Iterable[str]) -> dict[str, Any]:
    """One colour per method, the same in every panel of a figure."""
    cycle = _pyplot().rcParams["axes.prop_cycle"].by_key()["color"]
    return {m: cycle[i % len(cycle)] for i, m in enumerate(methods)}


def _stem(name: str, condition: str, several: bool) -> str:
    return f"{name}-{_slug(condition)}" if several else name


# ----------------------------------------------------------------------------- heatmap


def heatmap(db: sqlite_utils.Database, out_dir: Path, tolerance: int = 3,
            matrix: str | None = None, superseded: bool = False,
            formats: Sequence[str] = FORMATS[:2]) -> list[Path]:
    """Hard detection (%) per method x transition at +-k, rows sorted by mean."""
    plt = _pyplot()
    conditions = agg.group(results.load_cells(db, matrix, superseded), lambda c: c.condition)
    paths: list[Path] = []
    for condition, cells in conditions.items():
        transitions, methods = agg.transition_detection(cells, tolerance)
        if not methods:
            continue
        grid = np.array([[rates.get(tr, np.nan) for tr in transitions]
                         for rates in methods.values()])
        order = np.argsort(-np.nanmean(grid, axis=1), kind="stable")
        grid = grid[order]
        names = [list(methods)[i] for i in order]
        fig, ax = plt.subplots(figsize=(1.0 + 0.75 * len(transitions), 0.9 + 0.45 * len(names)))
        image = ax.imshow(grid, cmap="RdYlBu", vmin=0, vmax=100, aspect="auto")
        for (i, j), v in np.ndenumerate(grid):
            if np.isfinite(v):
                ax.text(j, i, f"{v:.0f}", ha="center", va="center", fontsize=7)
        ax.set_xticks(range(len(transitions)),
                      [t.replace("->", "→") for t in transitions], rotation=45, ha="right")
        ax.set_yticks(range(len(names)), names)
        ax.set_title(f"Hard detection (%) at ±{tolerance}: {condition}")
        fig.colorbar(image, ax=ax, label="%")
        paths += _save(fig, out_dir, _stem("heatmap", condition, len(conditions) > 1), formats)
    if not paths:
        raise EmptyResult("no detector episodes stored")
    return paths


# ----------------------------------------------------------------------------- crt / teaser


def _bars(ax: Any, labels: list[str], stats_: list[Any], color: Any = None) -> None:
    means = [s.mean for s in stats_]
    err = np.array([[s.mean - s.low, s.high - s.mean] for s in stats_]).T
    ax.bar(range(len(labels)), means, yerr=err, capsize=3, color=color)
    ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right")


def crt(db: sqlite_utils.Database, out_dir: Path, tolerance: int = 3,
        matrix: str | None = None, superseded: bool = False,
            formats: Sequence[str] = FORMATS[:2]) -> list[Path]:
    """Close-range time per method with 95% bootstrap CIs (stratified by seed)."""
    plt = _pyplot()
    cells = results.load_cells(db, matrix, superseded)
    conditions = {k: v for k, v in agg.group(cells, lambda c: c.condition).items()
                  if agg.has_metric(v, "crt")}
    if not conditions:
        raise EmptyResult("no close-range time stored (a domain with ee_distance)")
    paths: list[Path] = []
    for condition, ccells in conditions.items():
        methods = {m: agg.metric_stat(cs, "crt", ci=True)
                   for m, cs in agg.ordered_methods(ccells).items()}
        methods = {m: s for m, s in methods.items() if s is not None}
        fig, ax = plt.subplots(figsize=(1.5 + 0.6 * len(methods), 3.2))
        _bars(ax, list(methods), list(methods.values()), color="tab:orange")
        ax.set_ylabel("close-range time (steps < 0.15 m)")
        ax.set_title(f"Close-range time, 95% CI: {condition}")
        paths += _save(fig, out_dir, _stem("crt", condition, len(conditions) > 1), formats)
    return paths


def teaser(db: sqlite_utils.Database, out_dir: Path, tolerance: int = 3,
           matrix: str | None = None, superseded: bool = False,
            formats: Sequence[str] = FORMATS[:2]) -> list[Path]:
    """Post-switch collisions without detection and with each detector (95% CIs); the dashed
    line is the mean across detectors (the `benefit` table's "Detection" row)."""
    plt = _pyplot()
    name = "post_switch_collisions"
    cells = results.load_cells(db, matrix, superseded)
    conditions = {k: v for k, v in agg.group(cells, lambda c: c.condition).items()
                  if agg.has_metric(v, name)}
    if not conditions:
        raise EmptyResult("no post-switch collision metrics stored")
    paths: list[Path] = []
    for condition, ccells in conditions.items():
        methods = agg.ordered_methods(ccells)
        stats_ = {m: agg.metric_stat(cs, name, ci=True) for m, cs in methods.items()}
        labels = [m for m in methods if stats_[m] is not None]
        colors = ["tab:red" if methods[m][0].role == results.NO_DETECTION else "tab:blue"
                  for m in labels]
        fig, ax = plt.subplots(figsize=(1.5 + 0.6 * len(labels), 3.2))
        _bars(ax, labels, [stats_[m] for m in labels], color=colors)
        detecting = [stats_[m].mean for m in labels if methods[m][0].role != results.NO_DETECTION]
        if detecting:
            ax.axhline(float(np.mean(detecting)), color="tab:blue", ls="--", lw=1,
                       label="mean with detection")
            ax.legend(fontsize=7)
        ax.set_ylabel("post-switch collisions / episode")
        ax.set_title(f"Collisions without (red) and with detection: {condition}")
        paths += _save(fig, out_dir, _stem("teaser", condition, len(conditions) > 1), formats)
    return paths


# ----------------------------------------------------------------------------- traces


def _traces(db: sqlite_utils.Database, cells: list[results.StoredCell]
            ) -> dict[str, dict[int, results.Trace]]:
    """Decoded traces of the episodes in scope, per cell and episode."""
    shown = {(c.hash, e.idx) for c in cells for e in c.episodes}
    out: dict[str, dict[int, results.Trace]] = {}
    for trace in results.read_traces(db, {c.hash for c in cells}):
        if (trace.cell_hash, trace.idx) in shown:
            out.setdefault(trace.cell_hash, {})[trace.idx] = trace
    return out


def aligned_stack(series: Iterable[tuple], window: tuple[int, int]):
    """(taus, episodes x taus array): each (values, t_s, ...) series at tau = t - t_s in
    [window), NaN outside its episode; the array is None without series."""
    taus = np.arange(*window)
    stack = []
    for values, t_s, *_ in series:
        row = np.full(len(taus), np.nan)
        for i, tau in enumerate(taus):
            t = t_s + tau
            if 0 <= t < len(values):
                row[i] = values[t]
        stack.append(row)
    return taus, np.array(stack) if stack else None


def _aligned(series: Iterable[tuple], window: tuple[int, int]):
    """Mean over episodes of each series at tau = t - t_s in [window), NaN-aware."""
    taus, stack = aligned_stack(series, window)
    if stack is None:
        return taus, None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns stay NaN
        return taus, np.nanmean(stack, axis=0)


def _episode_index(cells: list[results.StoredCell]) -> dict[tuple[str, int], results.StoredEpisode]:
    return {(c.hash, e.idx): e for c in cells for e in c.episodes}


def adaptation(db: sqlite_utils.Database, out_dir: Path, tolerance: int = 3,
               matrix: str | None = None, superseded: bool = False,
            formats: Sequence[str] = FORMATS[:2]) -> list[Path]:
    """(A) post-switch collision rate over time since t_s; (B) its cumulative, per method."""
    plt = _pyplot()
    cells = results.load_cells(db, matrix, superseded)
    episodes = _episode_index(cells)
    traces = _traces(db, cells)
    conditions = agg.group(cells, lambda c: c.condition)
    paths: list[Path] = []
    for condition, ccells in conditions.items():
        curves = {}
        for method, mcells in agg.ordered_methods(ccells).items():
            series = []
            for c in mcells:
                for idx, trace in traces.get(c.hash, {}).items():
                    d = trace.arrays.get("signals/ee_distance")
                    if d is None or np.all(np.isnan(d)):
                        continue
                    events = np.zeros(len(d))
                    events[entries(d < COLLISION_M)] = 1.0
                    series.append((events, episodes[(c.hash, idx)].switch_time))
            if series:
                horizon = min(len(v) - t_s for v, t_s in series)
                taus, rate = _aligned(series, (1, max(horizon, 2)))
                curves[method] = (taus, rate)
        if not curves:
            continue
        fig, (ax_a, ax_b) = plt.subplots(1, 2, figsize=(9, 3.4), layout="constrained")
        kernel = np.ones(RATE_SMOOTHING) / RATE_SMOOTHING
        colors = _colors(curves)
        for method, (taus, rate) in curves.items():
            smooth = np.convolve(np.nan_to_num(rate), kernel, mode="same")
            ax_a.plot(taus, smooth, label=method, color=colors[method])
            ax_b.plot(taus, np.cumsum(np.nan_to_num(rate)), label=method, color=colors[method])
        ax_a.set(xlabel="steps since t_s", ylabel="collision events / step",
                 title=f"(A) post-switch collision rate ({RATE_SMOOTHING}-step mean)")
        ax_b.set(xlabel="steps since t_s", ylabel="cumulative collisions",
                 title="(B) cumulative post-switch collisions")
        ax_b.legend(fontsize=7)
        fig.suptitle(f"Adaptation dynamics: {condition} (traced episodes)")
        paths += _save(fig, out_dir, _stem("adaptation", condition, len(conditions) > 1), formats)
    if not paths:
        raise EmptyResult("no traced episodes with an ee_distance signal")
    return paths


def _scalar(trace: results.Trace, keys: tuple[str, ...]) -> np.ndarray:
    """Per step, the first of `keys` the detector reports in its internals (mean over a
    vector value), NaN where it reports none."""
    internals = trace.group("internals")
    for key in keys:
        if key in internals:
            values = internals[key].reshape(trace.steps, -1).astype(float)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN steps stay NaN
                return np.nanmean(values, axis=1)
    return np.full(trace.steps, np.nan)


def _vectors(trace: results.Trace) -> list[np.ndarray] | None:
    """The belief at each step: internals `belief` if reported, else the embedding, else
    the type distribution."""
    internals = trace.group("internals")
    candidates = [internals.get(k) for k in BELIEF_KEYS]
    candidates += [trace.arrays.get("embedding"), trace.arrays.get("type_probs")]
    for values in candidates:
        if values is not None and np.isfinite(values).all():
            return list(values.reshape(trace.steps, -1).astype(float))
    return None


def belief_change(vectors: list[np.ndarray], t_s: int) -> np.ndarray:
    """||v_t - v_{t_s-1}|| normalised by its mean over SETTLED steps after t_s (clipped to
    the episode).

    The Oracle's one-hot type belief gives a 0 -> 1 step; a value above 1 is an overshoot.
    """
    ref = vectors[max(t_s - 1, 0)]
    change = np.array([np.linalg.norm(v - ref) for v in vectors])
    settled = change[t_s + SETTLED[0]: t_s + SETTLED[1]]
    scale = float(np.mean(settled)) if len(settled) else 0.0
    return change / scale if scale > 0 else np.full(len(change), np.nan)


DYNAMICS_SERIES = ("update", "change", "delta", "error")


def dynamics_series(db: sqlite_utils.Database, cells: list[results.StoredCell]) -> dict[str, dict]:
    """Per condition and method (No-Detect has no belief), every traced episode's series
    (values, t_s, seed) of ||b_t - b_{t-1}||, the belief change, Delta_t and the action
    prediction error e_t; the figure and the `dynamics` table both read them."""
    episodes = _episode_index(cells)
    traces = _traces(db, cells)
    out: dict[str, dict[str, dict[str, list]]] = {}
    for condition, ccells in agg.group(cells, lambda c: c.condition).items():
        for method, mcells in agg.ordered_methods(ccells).items():
            if mcells[0].role == results.NO_DETECTION:
                continue
            kinds: dict[str, list] = {k: [] for k in DYNAMICS_SERIES}
            for c in mcells:
                for idx, trace in traces.get(c.hash, {}).items():
                    t_s = episodes[(c.hash, idx)].switch_time
                    for key, names in (("update", BELIEF_UPDATE_KEYS), ("delta", DELTA_KEYS),
                                       ("error", PRED_ERROR_KEYS)):
                        kinds[key].append((_scalar(trace, names), t_s, c.seed))
                    vectors = _vectors(trace)
                    if vectors is not None and t_s + SETTLED[0] < len(vectors):
                        kinds["change"].append((belief_change(vectors, t_s), t_s, c.seed))
            out.setdefault(condition, {})[method] = kinds
    return out


def dynamics(db: sqlite_utils.Database, out_dir: Path, tolerance: int = 3,
             matrix: str | None = None, superseded: bool = False,
            formats: Sequence[str] = FORMATS[:2]) -> list[Path]:
    """||b_t - b_{t-1}||, belief change against the Oracle's step, and Delta_t around t_s."""
    plt = _pyplot()
    paths: list[Path] = []
    series = dynamics_series(db, results.load_cells(db, matrix, superseded))
    several = len(series) > 1
    for condition, methods in series.items():
        panels: dict[str, dict[str, tuple]] = {"update": {}, "change": {}, "delta": {}}
        for method, kinds in methods.items():
            for key in panels:
                taus, mean = _aligned(kinds[key], WINDOW)
                if mean is not None and np.isfinite(mean).any():
                    panels[key][method] = (taus, mean, len(kinds[key]))
        shown = [k for k in ("update", "change", "delta") if panels[k]]
        if not shown:
            continue
        fig, axes = plt.subplots(len(shown), 1, figsize=(6, 2.4 * len(shown)), sharex=True,
                                 layout="constrained")
        axes = np.atleast_1d(axes)
        titles = {
            "update": ("‖b_t − b_{t−1}‖", "log"),
            "change": ("belief change (settled = 1)", "linear"),
            "delta": ("Δ_t (SSM step)", "linear"),
        }
        colors = _colors(dict.fromkeys(m for k in shown for m in panels[k]))
        for ax, key in zip(axes, shown, strict=True):
            for method, (taus, mean, n) in panels[key].items():
                ax.plot(taus, mean, label=f"{method} (n={n})", color=colors[method])
            ylabel, scale = titles[key]
            ax.set_ylabel(ylabel)
            ax.set_yscale(scale)
            ax.axvline(0, color="grey", lw=0.8, ls="--")
            ax.legend(fontsize=7)
        axes[-1].set_xlabel("steps since t_s")
        fig.suptitle(f"Internal dynamics around the switch: {condition}")
        paths += _save(fig, out_dir, _stem("dynamics", condition, several), formats)
    if not paths:
        raise EmptyResult("no traced episodes with detector internals or beliefs")
    return paths


# ----------------------------------------------------------------------------- operating


def operating(db: sqlite_utils.Database, out_dir: Path, tolerance: int = 3,
              matrix: str | None = None, superseded: bool = False,
              max_false_alarms: float = 1.0,
              formats: Sequence[str] = FORMATS[:2]) -> list[Path]:
    """Hard detection at +-k against false alarms per episode on the open-loop scoring
    episodes, one curve per method (the best detection at each budget, mean over seeds; the
    `operating` table's area in the legend), a marker where the calibrated threshold lands."""
    plt = _pyplot()
    if not max_false_alarms > 0:
        raise EmptyResult(f"operating: expected max_false_alarms > 0; got {max_false_alarms}")
    found = agg.openloop(db, results.load_cells(db, matrix, superseded), tolerance)
    if not found:
        raise EmptyResult("no open-loop scores stored (a matrix with openloop: {episodes: N})")
    by_hash = {f.cell.hash: f for f in found}
    conditions = agg.group([f.cell for f in found], lambda c: c.condition)
    budgets = np.linspace(0.0, max_false_alarms, 1001)
    paths: list[Path] = []
    for condition, cells in conditions.items():
        methods = agg.ordered_methods(cells)
        colors = _colors(methods)
        fig, ax = plt.subplots(figsize=(5.6, 4.0), layout="constrained")
        for method, mcells in methods.items():
            views = [by_hash[c.hash] for c in mcells]
            best = np.mean([v.curve.best_detection(budgets) for v in views], axis=0)
            area = np.mean([v.curve.area(max_false_alarms) for v in views])
            ax.step(budgets, 100 * best, where="post", color=colors[method],
                    label=f"{method} ({area:.2f})")
            fa = float(np.mean([v.calibrated[1] for v in views]))
            det = float(np.mean([v.calibrated[0] for v in views]))
            if fa <= max_false_alarms:
                ax.plot([fa], [100 * det], "o", color=colors[method], ms=5)
        ax.set(xlabel="false alarms per episode (budget)",
               ylabel=f"hard detection at ±{tolerance} (%)",
               xlim=(0, max_false_alarms), ylim=(-2, 102),
               title=f"Threshold-free detection, open loop: {condition}")
        ax.legend(fontsize=7, title="method (area)", title_fontsize=7, loc="lower right")
        paths += _save(fig, out_dir, _stem("operating", condition, len(conditions) > 1), formats)
    return paths
