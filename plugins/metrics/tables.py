"""The paper's tables, built from the store: build(db, tolerance, ci, matrix, superseded)
-> Table.

Every detection figure is recomputed from stored alarm times at `tolerance` (core/detection.py);
every "m ± s" is the mean and sd over seeds of per-seed means (aggregate.summarise). Cells are
those of the matrices' current definitions (of `matrix` alone when given; superseded ones too
with `superseded`), one row per configuration (regime.results.load_cells). With more than one
condition (domain label) in scope, rows carry a Domain column. Results not traceable to a
clean commit are footnoted.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import sqlite_utils

from regime import Column, EmptyResult, Stat, Table, effective_warmup, results, stats

from . import aggregate as agg
from .episode_metrics import STRATEGY_WITHIN

CONTROL_BUDGET_MS = 50.0  # paper Sec. "Metrics": a 50 ms control loop


def _conditions(cells: Sequence[results.StoredCell],
                need: Callable[[list[results.StoredCell]], bool] | None = None):
    by_condition = agg.group(cells, lambda c: c.condition)
    return {k: v for k, v in by_condition.items() if need is None or need(v)}


def _method_rows(
    conditions: dict[str, list[results.StoredCell]],
    row: Callable[[str, list[results.StoredCell]], dict[str, Any]],
    sort: Callable[[dict[str, Any]], Any] | None = None,
) -> tuple[list[dict[str, Any]], tuple[int, ...], bool]:
    """One row per (condition, method), blocks Oracle / detectors / No-Detect per condition."""
    rows: list[dict[str, Any]] = []
    blocks: list[tuple[str, int]] = []
    for condition, cells in conditions.items():
        entries = []
        for method, mcells in agg.ordered_methods(cells).items():
            r = {"Domain": condition, "Method": method, **row(method, mcells)}
            entries.append((agg.rank(mcells[0]), r))
        if sort is not None:
            entries.sort(key=lambda e: (e[0], sort(e[1])))
        for block, r in entries:
            rows.append(r)
            blocks.append((condition, block))
    privileged = any(c.privileged and c.role != results.ORACLE
                     for cells in conditions.values() for c in cells)
    return rows, agg.block_rules(blocks), privileged


def _lead(conditions: dict[str, list[results.StoredCell]]) -> list[Column]:
    cols = [Column("Method", align="l")]
    if len(conditions) > 1:
        cols.insert(0, Column("Domain", align="l"))
    return cols


def _method_table(db: sqlite_utils.Database, conditions: dict[str, list[results.StoredCell]],
                  row: Callable[[str, list[results.StoredCell]], dict[str, Any]],
                  columns: list[Column], *, title: str, label: str, note: str = "",
                  sort: Callable[[dict[str, Any]], Any] | None = None,
                  lead: list[Column] | None = None, caption: str | None = None) -> Table:
    """One row per (condition, method) (`_method_rows`) under the lead columns (default:
    Domain when there are several, Method) and `columns`, with the notes every table has."""
    rows, rules, privileged = _method_rows(conditions, row, sort)
    return Table(title=title, columns=(_lead(conditions) if lead is None else lead) + columns,
                 rows=rows, rules=rules, label=label, caption=caption,
                 notes=_notes(db, conditions, privileged, note))


def _notes(db: sqlite_utils.Database, cells: Any, privileged: bool, *extra: str) -> list[str]:
    """The table's own notes, the privileged mark's, then provenance footnotes."""
    if isinstance(cells, dict):
        cells = [c for cs in cells.values() for c in cs]
    return ([n for n in extra if n] + ([results.PRIVILEGED_NOTE] if privileged else [])
            + results.superseded_notes(cells) + results.provenance_notes(db, cells))


def _desc(stat: Stat | None) -> float:
    return -stat.mean if stat is not None and np.isfinite(stat.mean) else np.inf


# ----------------------------------------------------------------------------- perseed


def perseed(db: sqlite_utils.Database, tolerance: int = 3, ci: bool = False,
            matrix: str | None = None, superseded: bool = False) -> Table:
    """Hard detection rate (%) per seed at +-k, its mean, and R = min/max over seeds."""
    conditions = _conditions(results.load_cells(db, matrix, superseded))
    seeds = sorted({c.seed for cells in conditions.values() for c in cells})

    def row(_method, cells):
        rates = agg.detection_rates(cells, tolerance)
        out: dict[str, Any] = {f"S{s}": 100 * rates[s] if s in rates else None for s in seeds}
        out["Mean"] = agg.detection_stat(cells, tolerance, ci)
        out["Mean"] = Stat(out["Mean"].mean, None, out["Mean"].low, out["Mean"].high)
        out["R"] = stats.reliability(list(rates.values()))
        return out

    cols = [Column(f"S{s}", digits=1) for s in seeds]
    cols += [Column("Mean", digits=1), Column("R", digits=2)]
    return _method_table(
        db, conditions, row, cols, sort=lambda r: _desc(r["Mean"]),
        title=f"Hard detection rate (%) per seed at ±{tolerance}", label="tab:perseed",
        caption=f"Hard detection rate (%) per seed at ±{tolerance} step tolerance. "
        "R = min/max over seeds.",
        note="CI: 95% bootstrap over episodes, stratified by seed." if ci else "")


# ----------------------------------------------------------------------------- transitions


def transitions(db: sqlite_utils.Database, tolerance: int = 3, ci: bool = False,
                matrix: str | None = None, superseded: bool = False) -> Table:
    """Hard detection rate (%) per method x transition at +-k, pooled over seeds: the
    numbers of the `heatmap` figure."""
    conditions = _conditions(results.load_cells(db, matrix, superseded))
    rates = {k: agg.transition_detection(cells, tolerance) for k, cells in conditions.items()}
    names = sorted({t for shown, _ in rates.values() for t in shown})
    detecting = {k: [c for c in cells if c.method in rates[k][1]]
                 for k, cells in conditions.items()}
    detecting = {k: cells for k, cells in detecting.items() if cells}
    if not detecting:
        raise EmptyResult("no detector episodes stored")

    def row(method, cells):
        got = rates[cells[0].condition][1][method]
        values = [got[t] for t in names if t in got]
        return {**{t: got.get(t) for t in names},
                "Mean": float(np.mean(values)) if values else None}

    cols = [Column(t, header=t.replace("->", "→"), digits=0, align="c") for t in names]
    return _method_table(
        db, detecting, row, cols + [Column("Mean", digits=1)], sort=lambda r: -(r["Mean"] or 0),
        title=f"Hard detection rate (%) per transition at ±{tolerance}", label="tab:transitions",
        note="Pooled over the episodes of every seed; Mean: over transitions; the "
        "no-detection control is left out (it never alarms).")


# ----------------------------------------------------------------------------- benefit


def benefit(db: sqlite_utils.Database, tolerance: int = 3, ci: bool = False,
            matrix: str | None = None,
            superseded: bool = False) -> Table:
    """Post-switch collisions without detection vs the mean across detection methods."""
    name = "post_switch_collisions"
    conditions = _conditions(results.load_cells(db, matrix, superseded),
                             lambda cs: agg.has_metric(cs, name))
    if not conditions:
        raise EmptyResult("no post-switch collision metrics stored (a domain with ee_distance)")
    rows = []
    for condition, cells in conditions.items():
        lead = {"Domain": condition} if len(conditions) > 1 else {}
        off = [c for c in cells if c.role == results.NO_DETECTION]
        on = [c for c in cells if c.role != results.NO_DETECTION]
        without = agg.metric_stat(off, name, ci) if off else None
        # one stratum per (method, seed): each method weighs equally in the mean across methods
        v, s = [], []
        for c in on:
            for e in c.episodes:
                if name in e.metrics:
                    v.append(e.metrics[name])
                    s.append(f"{c.method}/{c.seed}")
        with_det = None
        if v:
            per_cell = stats.seed_means(v, s)
            per_seed: dict[int, list[float]] = {}
            for key, m in per_cell.items():
                per_seed.setdefault(int(str(key).rsplit("/", 1)[1]), []).append(m)
            seed_values = [float(np.mean(m)) for _, m in sorted(per_seed.items())]
            with_det = Stat(float(np.mean(list(per_cell.values()))), stats.spread(seed_values))
            if ci:
                interval = stats.stratified_bootstrap(v, s, "mean_of_means")
                with_det = Stat(with_det.mean, with_det.sd, interval.low, interval.high)
        n_methods = len({c.method for c in on})
        rows.append({**lead, "Condition": "No detection", "Post-Switch Collisions": without})
        plural = "s" if n_methods != 1 else ""
        rows.append({**lead, "Condition": f"Detection (mean across {n_methods} method{plural})",
                     "Post-Switch Collisions": with_det})
        reduction = None
        if without is not None and with_det is not None and without.mean:
            reduction = f"{100 * (1 - with_det.mean / without.mean):.0f}%"
        rows.append({**lead, "Condition": "Reduction", "Post-Switch Collisions": reduction})
    cols = ([Column("Domain", align="l")] if len(conditions) > 1 else [])
    cols += [Column("Condition", align="l"), Column("Post-Switch Collisions", align="c")]
    rules = tuple(i for i in range(2, len(rows), 3)) + tuple(range(3, len(rows), 3))
    return Table(
        title="Effect of regime-switch detection on post-switch collisions (lower is better)",
        columns=cols,
        rows=rows,
        rules=tuple(sorted(set(rules))),
        label="tab:benefit",
        notes=_notes(db, conditions, False, "± : sd across seeds of per-seed means."),
    )


# ----------------------------------------------------------------------------- full


def full(db: sqlite_utils.Database, tolerance: int = 3, ci: bool = False,
         matrix: str | None = None,
         superseded: bool = False) -> Table:
    """Latency (mean, median, P75, over detected), false alarms, collisions per method."""
    conditions = _conditions(results.load_cells(db, matrix, superseded))

    def row(_method, cells):
        lat_v, lat_s = agg.per_episode(cells, lambda e: e.detection(tolerance).latency)
        det_v, det_s = agg.per_episode(
            cells,
            lambda e: None if e.detection(tolerance).censored else e.detection(tolerance).latency,
        )
        fa_v, fa_s = agg.per_episode(cells, lambda e: float(e.detection(tolerance).false_alarms))
        return {
            "Latency": agg.summarise(lat_v, lat_s, ci),
            "Median": float(np.median(lat_v)) if len(lat_v) else None,
            "P75": float(np.percentile(lat_v, 75)) if len(lat_v) else None,
            "Lat. (detected)": agg.summarise(det_v, det_s, ci),
            "FA/ep": agg.summarise(fa_v, fa_s, ci, sd=False),
            "Post-Sw. Coll.": agg.metric_stat(cells, "post_switch_collisions", ci),
            "Total Coll.": agg.metric_stat(cells, "total_collisions", ci),
            "Type acc.": agg.metric_stat(cells, "type_accuracy_post", ci),
            "Right strat.": agg.summarise(
                *agg.per_episode(cells, lambda e: e.metrics.get("strategy_correct")), ci, 100.0
            ),
        }

    cols = [
        Column("Latency", header="Latency ↓", digits=1, align="c"),
        Column("Median", digits=1),
        Column("P75", digits=1),
        Column("Lat. (detected)", digits=1, align="c"),
        Column("FA/ep", digits=2),
        Column("Post-Sw. Coll.", header="Post-Sw. Coll. ↓", align="c"),
        Column("Total Coll.", header="Total Coll. ↓", align="c"),
        Column("Type acc.", header="Type acc. ↑", align="c"),
        Column("Right strat.", header="Right strat. % ↑", digits=1, align="c"),
    ]
    return _method_table(
        db, conditions, row, cols,
        title=f"Closed-loop performance (latency at ±{tolerance})", label="tab:full",
        note="Latency = t_det - t_s; an episode without detection is censored at the horizon "
        "(horizon - t_s). Median and P75 over all episodes; 'detected' excludes censored "
        "ones. FA/ep = false alarms per episode. Type acc. = argmax type belief correct "
        f"after t_s. Right strat. = % of episodes whose ego is on the strategy that suits "
        f"the partner's type {STRATEGY_WITHIN} steps after t_s.",
    )


# ----------------------------------------------------------------------------- adaptation


def adaptation(db: sqlite_utils.Database, tolerance: int = 3, ci: bool = False,
               matrix: str | None = None,
               superseded: bool = False) -> Table:
    """Detection %, post-switch collisions, close-range time and total collisions."""
    conditions = _conditions(results.load_cells(db, matrix, superseded),
                             lambda cs: agg.has_metric(cs, "crt"))
    if not conditions:
        raise EmptyResult("no close-range time stored (a domain with ee_distance)")

    def row(_method, cells):
        return {
            "Det%": agg.detection_stat(cells, tolerance, ci),
            "Post-Coll.": agg.metric_stat(cells, "post_switch_collisions", ci),
            "CRT": agg.metric_stat(cells, "crt", ci),
            "Total Coll.": agg.metric_stat(cells, "total_collisions", ci),
        }

    cols = [
        Column("Det%", header="Det% ↑", digits=1, align="c"),
        Column("Post-Coll.", header="Post-Coll. ↓", digits=1, align="c"),
        Column("CRT", header="CRT ↓", digits=1, align="c"),
        Column("Total Coll.", header="Total Coll. ↓", digits=1, align="c"),
    ]
    return _method_table(
        db, conditions, row, cols,
        title=f"Adaptation quality (detection at ±{tolerance})", label="tab:adaptation",
        note="CRT = close-range time (post-switch steps at < 0.15 m).")


# ----------------------------------------------------------------------------- overcooked


def _variants(cells: list[results.StoredCell]) -> dict[str, list[results.StoredCell]]:
    """Cells by condition x protocol (e.g. each Overcooked layout under v1 and v2)."""
    def variant(c: results.StoredCell) -> str:
        return c.condition if c.condition.endswith(c.protocol) else f"{c.condition} {c.protocol}"

    return agg.group(cells, variant)


def overcooked(db: sqlite_utils.Database, tolerance: int = 3, ci: bool = False,
               matrix: str | None = None, superseded: bool = False,
               domain: str | None = None) -> Table:
    """Detection floor (mu - sigma, %) and CV across seeds per condition x protocol variant
    (the paper's: Overcooked layouts x v1/v2), of every cell in scope or, with `domain` (a
    domain plugin name or label; a matrix's `tables:` entry can give it), of that domain's."""
    cells = results.load_cells(db, matrix, superseded)
    if domain is not None:
        cells = [c for c in cells if domain in (c.domain, c.domain_label)]
        if not cells:
            raise EmptyResult(f"overcooked: no episodes of domain {domain!r} in scope")
    conditions = _variants(cells)
    methods: dict[str, dict[str, list[results.StoredCell]]] = {}
    for condition, cells in conditions.items():
        for method, mcells in agg.ordered_methods(cells).items():
            methods.setdefault(method, {})[condition] = mcells
    rows = []
    for method, per in methods.items():
        row: dict[str, Any] = {"Method": method}
        for condition in conditions:
            rates = list(agg.detection_rates(per.get(condition, []), tolerance).values())
            row[f"{condition} floor"] = 100 * stats.detection_floor(rates) if rates else None
            row[f"{condition} CV"] = stats.coefficient_of_variation(rates) if rates else None
        rows.append(row)
    def mean_floor(row: dict[str, Any]) -> float:
        floors = [v for k, v in row.items() if k.endswith("floor") and v is not None
                  and np.isfinite(v)]
        return -float(np.mean(floors)) if floors else np.inf  # undefined floors sort last

    rows.sort(key=mean_floor)
    cols = [Column("Method", align="l")]
    for condition in conditions:
        cols += [Column(f"{condition} floor", header=f"{condition} Fl.", digits=0),
                 Column(f"{condition} CV", header=f"{condition} CV", digits=3)]
    return Table(
        title=f"Detection reliability across conditions and variants (±{tolerance})",
        columns=cols,
        rows=rows,
        label="tab:overcooked",
        notes=_notes(db, conditions, False, "Floor = mean - sd of the per-seed detection rate "
                     "(%); CV = sd / mean across seeds."),
    )


def cooking(db: sqlite_utils.Database, tolerance: int = 3, ci: bool = False,
            matrix: str | None = None,
            superseded: bool = False) -> Table:
    """Detection and soups delivered before / after the change per condition x protocol, of
    the cells whose domain reports soups (Overcooked's)."""
    cells = results.load_cells(db, matrix, superseded)
    conditions = {k: v for k, v in _variants(cells).items() if agg.has_metric(v, "soups_before")}
    if not conditions:
        raise EmptyResult("no soups stored (a domain that reports a soups signal)")

    def row(_method, cells):
        return {
            "Det%": agg.detection_stat(cells, tolerance, ci),
            "Soups before": agg.metric_stat(cells, "soups_before", ci),
            "Soups after": agg.metric_stat(cells, "soups_after", ci),
            "Reward": agg.metric_stat(cells, "reward_total", ci),
        }

    lead = [Column("Domain", header="Layout / variant", align="l"), Column("Method", align="l")]
    cols = [Column("Det%", digits=1, align="c"), Column("Soups before", digits=2, align="c"),
            Column("Soups after", digits=2, align="c"), Column("Reward", digits=1, align="c")]
    return _method_table(
        db, conditions, row, cols, lead=lead,
        title=f"Detection (±{tolerance}) and soups delivered around the change",
        label="tab:cooking", note="Before: t <= t_s; after: t > t_s (t_s = the scored change).")


# ----------------------------------------------------------------------------- separability

def separability(db: sqlite_utils.Database, tolerance: int = 3, ci: bool = False,
                 matrix: str | None = None,
                 superseded: bool = False) -> Table:
    """Bhattacharyya distances of per-type Gaussian fits of embeddings, and silhouette, in a
    common whitened PCA projection (core/stats.py `separability`)."""
    loaded = results.load_cells(db, matrix, superseded)
    cells = agg.group(loaded, lambda c: c.hash)  # a cell several matrices define is in each
    data: dict[tuple[str, str], tuple[list, list]] = {}
    for trace in results.read_traces(db, cells):
        embedding = trace.arrays.get("embedding")
        if embedding is None:
            continue
        for cell in cells[trace.cell_hash]:
            if trace.idx not in {e.idx for e in cell.episodes}:
                continue
            keep = np.arange(trace.steps) >= effective_warmup(cell.episodes[0].warmup)
            keep &= np.all(np.isfinite(embedding.reshape(trace.steps, -1)), axis=1)
            xs, ys = data.setdefault((cell.condition, cell.method), ([], []))
            xs.append(embedding.reshape(trace.steps, -1)[keep].astype(float))
            ys += [t for t, k in zip(trace.partner_type, keep, strict=True) if k]
    found, shown, notes = [], [], []
    for (condition, method), (xs, ys) in data.items():
        if len({x.shape[1] for x in xs}) != 1:
            notes.append(f"{method} ({condition}): embeddings of several widths, left out.")
            continue
        try:
            sep = stats.separability(np.concatenate(xs), ys)
        except ValueError as exc:
            notes.append(f"{method} ({condition}) left out: {exc}.")
            continue
        if sep.left_out:
            notes.append(f"{method} ({condition}): types {', '.join(sep.left_out)} have fewer "
                         f"than {stats.MIN_POINTS_PER_TYPE} points, left out.")
        shown += [c for c in loaded if (c.condition, c.method) == (condition, method)]
        found.append({
            "Domain": condition,
            "Method": method,
            "Min Dist.": sep.min_distance,
            "Mean Dist.": sep.mean_distance,
            "Silhouette": sep.silhouette,
            "Hardest Pair": "–".join(sep.hardest_pair),
            "Dim": sep.dim,
            "Points": len(ys),
        })
    if not found:
        raise EmptyResult("no traced embeddings of two or more partner types with at least "
                          f"{stats.MIN_POINTS_PER_TYPE} points each")
    order = list(dict.fromkeys(c.condition for c in loaded))  # storage order
    found.sort(key=lambda r: (order.index(r["Domain"]), -r["Mean Dist."]))
    several = len({r["Domain"] for r in found}) > 1
    cols = [Column("Domain", align="l")] if several else []
    cols += [Column("Method", header="Model", align="l"), Column("Min Dist.", digits=2),
             Column("Mean Dist.", digits=2), Column("Silhouette", digits=2),
             Column("Hardest Pair", align="l"), Column("Dim", digits=0),
             Column("Points", digits=0)]
    return Table(
        title="Representation analysis: type separability of embeddings",
        columns=cols,
        rows=found,
        label="tab:separability",
        notes=_notes(db, shown, False,
                     "Traced embeddings (steps at or after warm-up, labelled by the true type), "
                     f"projected to their first {stats.SEPARABILITY_DIM} principal components "
                     "(Dim: fewer when the embedding has lower rank), sphered by the within-type "
                     "covariance; Bhattacharyya distance between per-type Gaussian fits with "
                     "Ledoit-Wolf covariance; hardest pair = the closest types; silhouette "
                     "(scikit-learn) in the same projection. "
                     f"Types with fewer than {stats.MIN_POINTS_PER_TYPE} points are left out.",
                     *notes),
    )


# ----------------------------------------------------------------------------- ablation


def ablation_reference(detector: str, by_label: dict[str, list[results.StoredCell]]) -> str:
    """The full model when no reference is named: the configuration labelled with the
    detector plugin's own name, else the one with the fewest components switched off
    (boolean params set to false), first on ties."""
    if detector in by_label:
        return detector

    def switched_off(label: str) -> int:
        params = by_label[label][0].spec.get("detector", {}).get("params", {})
        return sum(1 for v in params.values() if v is False)

    return min(by_label, key=switched_off)


def _ablated(cells: list[results.StoredCell], reference: str | None) -> tuple[str, str | None]:
    """(detector plugin, reference row label or None) of the ablation."""
    if reference is not None:
        hits = [c for c in cells if reference in (c.method, c.detector_label)]
        if not hits:
            known = ", ".join(dict.fromkeys(repr(c.method) for c in cells))
            raise EmptyResult(f"ablation: reference {reference!r} is not a configuration in "
                              f"scope; known: {known}")
        return hits[0].detector, hits[0].method
    configs = {d: len({c.method for c in cs}) for d, cs in agg.group(cells, lambda c: c.detector)
               .items()}
    most = max(configs.values())
    candidates = [d for d, n in configs.items() if n == most]
    if most < 2 or len(candidates) > 1:
        raise EmptyResult("ablation: no single detector with several configurations in scope; "
                          "name the full model (reference=LABEL, or --matrix the ablation's)")
    return candidates[0], None


def ablation(db: sqlite_utils.Database, tolerance: int = 3, ci: bool = False,
             matrix: str | None = None, superseded: bool = False,
             reference: str | None = None) -> Table:
    """Switch F1 and latency of each configuration of one detector, Δ to its reference in
    each condition. `reference` (a row label; a matrix's `tables:` entry can give it) is
    the full model, and the rows are every configuration of its detector plugin. Without
    it, the detector with the most configurations in scope is ablated (ablation_reference)."""
    detector, reference = _ablated(results.load_cells(db, matrix, superseded), reference)
    cells = [c for c in results.load_cells(db, matrix, superseded) if c.detector == detector]
    conditions = agg.group(cells, lambda c: c.condition)
    by_label = agg.group(cells, lambda c: c.method)
    labels = list(by_label)
    reference = reference or ablation_reference(detector, by_label)
    loops = {cond: _loop(ccells) for cond, ccells in conditions.items()}
    table: dict[str, dict[str, Any]] = {label: {"Configuration": label} for label in labels}
    for condition, ccells in conditions.items():
        in_condition = agg.group(ccells, lambda c: c.method)
        for label, lcells in in_condition.items():
            lat_v, lat_s = agg.per_episode(lcells, lambda e: e.detection(tolerance).latency)
            table[label][f"{condition} F1"] = agg.f1_stat(lcells, tolerance)
            table[label][f"{condition} Lat."] = agg.summarise(lat_v, lat_s, ci)
        ref = table[reference]
        for label in in_condition:
            f1, ref_f1 = table[label].get(f"{condition} F1"), ref.get(f"{condition} F1")
            lat, ref_lat = table[label].get(f"{condition} Lat."), ref.get(f"{condition} Lat.")
            if label == reference:
                table[label][f"{condition} ΔF1"] = table[label][f"{condition} ΔLat."] = "—"
                continue
            if f1 is not None and ref_f1 is not None and ref_f1.mean:
                table[label][f"{condition} ΔF1"] = f"{100 * (f1.mean / ref_f1.mean - 1):+.0f}%"
            if lat is not None and ref_lat is not None:
                table[label][f"{condition} ΔLat."] = f"{lat.mean - ref_lat.mean:+.1f}"
    rows = [table[reference]] + [table[label] for label in labels if label != reference]
    same_loop = len(set(loops.values())) == 1
    cols = [Column("Configuration", align="l")]
    for condition in conditions:
        f1_header = f"{condition} F1" + ("" if same_loop else f" ({loops[condition]})")
        cols += [
            Column(f"{condition} F1", header=f1_header, digits=3, align="c"),
            Column(f"{condition} ΔF1", header="Δ", align="r"),
            Column(f"{condition} Lat.", header=f"{condition} Lat.", digits=1, align="c"),
            Column(f"{condition} ΔLat.", header="Δ", align="r"),
        ]
    what = f"{next(iter(loops.values()))} switch F1" if same_loop else "switch F1"
    return Table(
        title=f"Ablation of {detector}: {what} and latency at ±{tolerance}",
        columns=cols,
        rows=rows,
        rules=(1,) if len(rows) > 1 else (),
        label="tab:ablation",
        notes=_notes(db, cells, False,
                     f"Reference: {reference!r} in each condition. F1: alarms matched one-to-one "
                     f"to true changes within ±{tolerance}, pooled per seed, mean ± sd over "
                     "seeds; open-loop: the ego never adapts (a never-adapting adapter), "
                     "closed-loop: it adapts on alarms. Latency is that of the same episodes."),
    )


def _loop(cells: list[results.StoredCell]) -> str:
    adapts = {c.adapts for c in cells}
    return "open-loop" if adapts == {False} else "closed-loop" if adapts == {True} else "mixed"


# ----------------------------------------------------------------------------- operating

MAX_FALSE_ALARMS = 1.0  # the area's budget: up to one false alarm per episode
BUDGET = 0.1  # the fixed budget of the "Det. at FA <= b" column


def operating(db: sqlite_utils.Database, tolerance: int = 3, ci: bool = False,
              matrix: str | None = None, superseded: bool = False,
              max_false_alarms: float = MAX_FALSE_ALARMS, budget: float = BUDGET) -> Table:
    """Threshold-free detection on the open-loop scoring episodes: the normalised area
    under hard detection at +-k against false alarms per episode up to `max_false_alarms`,
    the best detection at `budget` false alarms per episode, and where the calibrated
    threshold lands on those episodes. Mean ± sd over seeds (one curve per seed)."""
    if not (max_false_alarms > 0 and budget >= 0):
        raise EmptyResult(f"operating: expected max_false_alarms > 0 and budget >= 0; got "
                          f"{max_false_alarms} and {budget}")
    found = agg.openloop(db, results.load_cells(db, matrix, superseded), tolerance)
    if not found:
        raise EmptyResult("no open-loop scores stored (a matrix with openloop: {episodes: N})")
    by_hash = {f.cell.hash: f for f in found}
    conditions = _conditions([f.cell for f in found])

    def seed_stat(values: list[float], scale: float = 1.0) -> Stat:
        return Stat(float(np.mean(values)) * scale, stats.spread(values) * scale)

    def row(_method, cells):
        views = [by_hash[c.hash] for c in cells]
        return {
            "Area": seed_stat([v.curve.area(max_false_alarms) for v in views]),
            "Det. budget": seed_stat([float(v.curve.best_detection(budget)) for v in views],
                                     100.0),
            "Det. cal.": seed_stat([v.calibrated[0] for v in views], 100.0),
            "FA cal.": seed_stat([v.calibrated[1] for v in views]),
            "Episodes": sum(v.curve.episodes for v in views),
        }

    cols = [
        Column("Area", header=f"Area (FA ≤ {max_false_alarms:g}) ↑", digits=3, align="c"),
        Column("Det. budget", header=f"Det% (FA ≤ {budget:g}) ↑", digits=1, align="c"),
        Column("Det. cal.", header="Det% (cal.)", digits=1, align="c"),
        Column("FA cal.", header="FA/ep (cal.)", digits=2, align="c"),
        Column("Episodes", digits=0),
    ]
    return _method_table(
        db, conditions, row, cols,
        title=f"Threshold-free detection at ±{tolerance} on open-loop episodes",
        label="tab:operating",
        note=f"Open-loop scoring episodes (the ego never adapts; seeds disjoint from training, "
        f"validation and test), one curve per seed: hard detection at ±{tolerance} against "
        "false alarms per episode as the threshold sweeps every score (the one alarm "
        "rule and detection definition). Det% at a budget = the best detection of any "
        f"threshold with at most that many false alarms per episode; Area = its mean over "
        f"budgets 0 to {max_false_alarms:g} (1 = every switch, no false alarm). 'cal.' = "
        "at the threshold calibrated on validation episodes. Mean ± sd over seeds"
        + ("; no bootstrap CI (the area is not a mean over episodes)." if ci else "."),
    )


# ----------------------------------------------------------------------------- paired


def _flat(spec: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in spec.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _differences(reference: results.StoredCell, cell: results.StoredCell) -> str:
    """What `cell`'s resolved spec sets otherwise than `reference`'s, as 'key a → b' (the
    code versions, the seed and the label are not options; the domain and the detector's
    params are the same by pairing)."""
    def options(c: results.StoredCell) -> dict[str, Any]:
        flat = _flat({k: v for k, v in c.spec.items() if k not in ("code", "seed", "domain")})
        flat.pop("detector.label", None)
        return flat

    a, b = options(reference), options(cell)
    return "; ".join(f"{k} {a.get(k, '–')} → {b.get(k, '–')}" for k in sorted(a.keys() | b.keys())
                     if a.get(k) != b.get(k)) or "none"


def paired(db: sqlite_utils.Database, tolerance: int = 3, ci: bool = False,
           matrix: str | None = None, superseded: bool = False,
           max_false_alarms: float = MAX_FALSE_ALARMS, seeds: bool = True) -> Table:
    """`matrix`'s cells beside every other stored cell that faces the very same episodes (the
    same resolved domain and seed) with the same detector and params: what a change of the
    rest (e.g. the reduced scale's epochs, the adapter) does, episode for episode. Each pair
    compares only the test episodes both played; the open-loop area only where both scored
    the same number of open-loop episodes. `seeds=False`: where a method pairs on several
    seeds, only its rows over all of them."""
    if matrix is None:
        raise EmptyResult("paired: name the matrix whose cells to pair (--matrix)")
    stored = results.load_cells(db, None, superseded)  # every matrix's episodes, read once
    mine = sorted((c for c in stored if c.matrix == matrix),
                  key=lambda c: (agg.rank(c), c.method, c.seed))
    if not mine:
        results.load_cells(db, matrix, superseded)  # raises its EmptyResult naming the matrix
    others = [c for c in stored if c.matrix != matrix]
    pairs = [(cell, other) for cell in mine for other in others
             if other.seed == cell.seed and other.detector == cell.detector
             and other.spec.get("domain") == cell.spec.get("domain")
             and other.spec["detector"]["params"] == cell.spec["detector"]["params"]]
    paired_cells = list({c.hash: c for pair in pairs for c in pair}.values())
    curves = {v.cell.hash: v.curve for v in agg.openloop(db, paired_cells, tolerance)}
    Pair = tuple[results.StoredCell, results.StoredCell, set[int]]  # (cell, other, shared)
    groups: dict[tuple[str, str], list[Pair]] = {}
    for cell, other in pairs:
        shared = {e.idx for e in cell.episodes} & {e.idx for e in other.episodes}
        if shared:
            groups.setdefault((cell.method, other.matrix), []).append((cell, other, shared))

    def side(cells: list[results.StoredCell], shared: list[set[int]], seed: Any,
             differs: str | None, areas: list[float] | None) -> dict[str, Any]:
        """One row over `cells` (one per seed), each on its shared episodes."""
        views = [replace(c, episodes=[e for e in c.episodes if e.idx in ep])
                 for c, ep in zip(cells, shared, strict=True)]
        fa = [float(np.mean([e.detection(tolerance).false_alarms for e in v.episodes]))
              for v in views]
        one = len(views) == 1
        return {"Method": cells[0].method, "Seed": seed, "Matrix": cells[0].matrix,
                "Det": agg.detection_stat(views, tolerance, ci),
                "F1": agg.cell_f1(views[0], tolerance) if one else agg.f1_stat(views, tolerance),
                "FA": fa[0] if one else Stat(float(np.mean(fa)), stats.spread(fa)),
                "Area": None if areas is None else areas[0] if one else Stat(
                    float(np.mean(areas)), stats.spread(areas)),
                "Episodes": sum(len(v.episodes) for v in views), "Differs": differs}

    def area_pair(cell: results.StoredCell, other: results.StoredCell
                  ) -> tuple[float, float] | None:
        a, b = curves.get(other.hash), curves.get(cell.hash)
        if a is None or b is None or a.episodes != b.episodes:
            return None
        return a.area(max_false_alarms), b.area(max_false_alarms)

    rows: list[dict[str, Any]] = []
    rules: list[int] = []
    for group in groups.values():
        group.sort(key=lambda g: g[0].seed)
        areas = [area_pair(cell, other) for cell, other, _ in group]
        for (cell, other, shared), area in zip(group, areas, strict=True):
            if len(group) > 1 and not seeds:
                break
            if rows:
                rules.append(len(rows))
            rows += [side([other], [shared], other.seed, None,
                          None if area is None else [area[0]]),
                     side([cell], [shared], cell.seed, _differences(other, cell),
                          None if area is None else [area[1]])]
        if len(group) > 1:  # the mean over seeds of each side
            if rows:
                rules.append(len(rows))
            cells, others, shared = (list(x) for x in zip(*group, strict=True))
            differs = {_differences(o, c) for c, o, _ in group}
            both = None if None in areas else areas
            rows += [side(others, shared, "all", None,
                          None if both is None else [a[0] for a in both]),
                     side(cells, shared, "all", differs.pop() if len(differs) == 1 else "varies",
                          None if both is None else [a[1] for a in both])]
    if not rows:
        raise EmptyResult(f"paired: no stored cell of another matrix faces the episodes of "
                          f"{matrix!r}'s cells with the same detector and params")
    return Table(
        title=f"{matrix} beside the same detectors on the same episodes (±{tolerance})",
        columns=[Column("Method", align="l"), Column("Seed", digits=0),
                 Column("Matrix", align="l"), Column("Det", header=f"Det% ±{tolerance}",
                                                      digits=1, align="c"),
                 Column("F1", digits=3), Column("FA", header="FA/ep", digits=2),
                 Column("Area", header=f"Area (FA ≤ {max_false_alarms:g})", digits=3),
                 Column("Episodes", digits=0), Column("Differs", align="l")],
        rows=rows,
        rules=tuple(rules),
        label="tab:paired",
        notes=_notes(db, mine + [o for o in others if o.matrix in {r["Matrix"] for r in rows}],
                     False, "Pairs: the same resolved domain, seed, detector and detector "
                     "params, so both rows "
                     "score the same test episodes (Episodes: those both played). Det%"
                     + (" with 95% bootstrap CI over episodes" if ci else "")
                     + "; F1 and FA/ep at the calibrated threshold; Area: threshold-free, on the "
                     "shared open-loop scoring episodes (– where either has none). Differs: the "
                     "options the second row's cell sets otherwise. Seed 'all': mean ± sd over "
                     "the paired seeds of each side."),
    )


# ----------------------------------------------------------------------------- inference


def _latency_label(bench: results.Benchmark) -> str:
    """The detector's name, with the options it was timed with unless they were its defaults
    (`regime bench latency --param`), so such a row never stands for the default."""
    options = bench.figures.get("options") or {}
    given = ", ".join(f"{k}={v}" for k, v in sorted(options.items()))
    return f"{bench.name} ({given})" if given else bench.name


def inference(db: sqlite_utils.Database, tolerance: int = 3, ci: bool = False,
              matrix: str | None = None,
              superseded: bool = False) -> Table:
    """Per-step latency of each detector from the latest stored latency benchmark; with
    `matrix`, the latest of those run for that matrix or for none in particular."""
    latest: dict[tuple[str, str], results.Benchmark] = {}
    for bench in results.load_benchmarks(db, "latency"):
        if matrix is None or bench.matrix in (None, "", matrix):
            latest[(_latency_label(bench), bench.mode or "")] = bench
    if not latest:
        raise EmptyResult("no latency benchmark stored (run `regime bench latency`)")
    dirty = sorted({b.git_commit[:7] for b in latest.values() if b.git_dirty and b.git_commit})
    rows = []
    for (name, mode), bench in sorted(latest.items(), key=lambda kv: kv[1].mean_ms or np.inf):
        mean = bench.mean_ms
        rows.append({
            "Method": name,
            "Mode": mode,
            "Params": bench.params,
            "Mean (ms)": mean,
            "P99 (ms)": bench.p99_ms,
            "Budget": f"{100 * mean / CONTROL_BUDGET_MS:.1f}%" if mean is not None else None,
            "Host": bench.host or "",
        })
    return Table(
        title=f"Inference latency per step (budget: {CONTROL_BUDGET_MS:.0f} ms control step)",
        columns=[Column("Method", align="l"), Column("Mode", align="l"), Column("Params"),
                 Column("Mean (ms)", digits=2), Column("P99 (ms)", digits=2),
                 Column("Budget"), Column("Host", align="l")],
        rows=rows,
        label="tab:inference",
        notes=[f"‡ Dirty tree: measured with uncommitted changes to tracked files "
               f"(commit {', '.join(dirty)})."] if dirty else [],
    )
