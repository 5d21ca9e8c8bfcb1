"""Why does a learned detector detect what it detects? Diagnostics on training and validation
episodes only (`regime bench diagnose`): nothing here generates or reads a test episode, and
nothing is selected.

For each variant of each detector (its matrix configuration, the switch weighting
`switch_pos_weight` at fixed values, each pathway switched off, whole episodes instead of
windows, the weights of the epoch with the lowest validation loss instead of the last),
fitted through the runner's own path (the same datasets and checkpoints as
`regime run` of that matrix and seed):

- learning curves: every loss term (act, type, switch, and a model's own terms such as
  UA-ToM's prototype and multi-scale losses) per epoch, on training batches and on the
  validation episodes;
- the switch head on validation episodes: the calibrated threshold (the runner's rule) and
  where it lands among the scores, hard detection / late / missed at +-k and false alarms
  per episode there, the threshold-free area (core/detection.py operating_curve), the
  reliability of s_t against the switch label (raw, and with the odds divided by the
  switch weight the head was trained with), and the mean of s_t and of every per-step
  internal the model reports (UA-ToM's prediction error e_t, Delta_t, ...) around t_s,
  beside its mean far from any change.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from regime.core.matrix import DetectorEntry, Matrix, expand
from regime.core.registry import Registry

FAMILIES = ("pos-weight", "pathways", "train-on", "select")
POS_WEIGHTS = (1.0, 4.0, 16.0)  # fixed switch weights beside the balanced default
BINS = 10  # reliability bins of s_t on [0, 1]
LAGS = (-5, 16)  # steps around t_s of the mean-score profile
MAX_FALSE_ALARMS = 1.0  # the area's budget (the `operating` table's default)
BUDGET = 0.1  # false alarms per episode of the fixed-budget detection


@dataclass(frozen=True)
class Variant:
    label: str
    detector: str
    params: dict[str, Any]
    family: str  # "matrix", or one of FAMILIES
    change: str  # what differs from the matrix configuration ("" for it)


def variants(registry: Registry, matrix: Matrix, detectors: Sequence[str],
             families: Sequence[str] = FAMILIES,
             pos_weights: Sequence[float] = POS_WEIGHTS) -> list[Variant]:
    """The matrix configuration of each detector, then its variants by family. Pathways are
    the boolean options that are on by default (each switched off alone)."""
    out = []
    learned = sorted(n for n in registry.names("detector")
                     if getattr(registry.get("detector", n), "learned", False))
    for name in detectors:
        if name not in learned:
            raise ValueError(f"--detector {name}: expected a learned detector, one of "
                             f"{', '.join(learned)}")
        cls = registry.get("detector", name)
        base = next((dict(d.params) for d in matrix.detectors if d.name == name), {})
        config = cls.Config.model_validate(base)
        fields = cls.Config.model_fields
        out.append(Variant(name, name, base, "matrix", ""))
        if "pos-weight" in families:
            for weight in pos_weights:
                change = f"switch_pos_weight={weight:g}"
                out.append(Variant(f"{name} {change}", name,
                                   {**base, "switch_pos_weight": float(weight)}, "pos-weight",
                                   change))
        if "pathways" in families:
            for field, info in fields.items():
                if info.annotation is bool and info.default is True and getattr(config, field):
                    out.append(Variant(f"{name} -{field}", name, {**base, field: False},
                                       "pathways", f"{field}=false"))
        if "train-on" in families:
            other = "episodes" if config.train_on == "windows" else "windows"
            out.append(Variant(f"{name} train_on={other}", name, {**base, "train_on": other},
                               "train-on", f"train_on={other}"))
        if "select" in families:
            other = "best-val" if config.select == "last" else "last"
            out.append(Variant(f"{name} select={other}", name, {**base, "select": other},
                               "select", f"select={other}"))
    return out


def _cells(registry: Registry, matrix: Matrix, domain_label: str, found: list[Variant],
           seed: int, training: dict[str, Any]):
    """One cell per variant: the matrix with only that domain, seed and detector entries."""
    entry = next(d for d in matrix.domains if d.key == domain_label)
    spec = matrix.model_copy(update={
        "seeds": [seed],
        "domains": [entry.model_copy(update={"evaluate": True})],
        "detectors": [DetectorEntry(name=v.detector, label=v.label, params=v.params)
                      for v in found],
        "training": matrix.training.model_copy(update=training),
    })
    return expand(spec, registry)


def reliability(scores: np.ndarray, labels: np.ndarray, bins: int = BINS) -> list[dict]:
    """Per equal-width bin of s_t: steps, mean s_t and the share of them labelled a switch."""
    edges = np.linspace(0.0, 1.0, bins + 1)
    index = np.clip(np.searchsorted(edges, scores, side="right") - 1, 0, bins - 1)
    rows = []
    for b in range(bins):
        inside = index == b
        n = int(inside.sum())
        rows.append({"bin": f"{edges[b]:.1f}-{edges[b + 1]:.1f}", "steps": n,
                     "mean_s": float(scores[inside].mean()) if n else None,
                     "switch_share": float(labels[inside].mean()) if n else None})
    return rows


def calibration_error(scores: np.ndarray, labels: np.ndarray, bins: int = BINS) -> float:
    """Expected calibration error: the step-weighted mean |mean s - switch share| over bins."""
    rows = reliability(scores, labels, bins)
    return float(sum(r["steps"] * abs(r["mean_s"] - r["switch_share"])
                     for r in rows if r["steps"]) / max(len(scores), 1))


def unweighted(scores: np.ndarray, pos_weight: float) -> np.ndarray:
    """s_t with its odds divided by the switch weight it was trained with: a cross-entropy
    that weighs positives w times is minimised by odds w times the label's."""
    return scores / (scores + pos_weight * (1.0 - scores))


def validation_report(detector: Any, data: Any, tolerance: int, switch_width: int,
                      pos_weight: float | None) -> dict[str, Any]:
    """The switch head on validation episodes (see the module docstring)."""
    from regime.core.calibration import choose_threshold, stream_scores
    from regime.core.detection import (
        alarm_onsets,
        effective_warmup,
        operating_curve,
        score_episode,
    )
    from regime.core.training import switch_labels

    scores = stream_scores(detector, data)
    changes = [[int(c) for c in row if c >= 0] for row in data.change_times]
    cal = choose_threshold(scores, changes, detector.warmup, tolerance)
    threshold = cal["threshold"]
    hits = [score_episode(alarm_onsets(s, threshold, detector.warmup), int(ts), data.horizon,
                          tolerance, detector.warmup, ch)
            for s, ts, ch in zip(scores, data.switch_times, changes, strict=True)]
    start = effective_warmup(detector.warmup)
    live = scores[:, start:]
    labels = switch_labels(data.change_times, data.horizon, switch_width)[:, start:]
    curve = operating_curve(scores, data.switch_times, changes, tolerance, detector.warmup)
    far = np.ones_like(scores, dtype=bool)  # steps away from every change
    for i, ch in enumerate(changes):
        for c in ch:
            far[i, max(c - 10, 0):c + 30] = False
    far[:, :start] = False
    series = {"switch_prob": scores}
    out = detector.forward_episodes(data.obs, data.previous_actions(), data.types)
    if out is not None:  # = streaming (tests); per-step internals
        series.update({k: v.numpy() for k, v in out.internals.items()
                       if tuple(v.shape) == scores.shape})
    profile = {name: {**lag_means(values, data.switch_times), "far": float(values[far].mean())
                      if far.any() else None}
               for name, values in series.items()}
    report = {
        "threshold": threshold,
        "threshold_quantile": float((live < threshold).mean()),
        "val_f1": cal["f1"],
        "detected": float(np.mean([h.detected for h in hits])),
        "late": float(np.mean([h.t_det is not None and not h.detected for h in hits])),
        "missed": float(np.mean([h.t_det is None for h in hits])),
        "false_alarms": float(np.mean([h.false_alarms for h in hits])),
        "area": curve.area(MAX_FALSE_ALARMS),
        "detect_at_budget": float(curve.best_detection(BUDGET)),
        "ece": calibration_error(live.ravel(), labels.ravel()),
        "mean_s_switch": float(live[labels > 0].mean()) if labels.any() else None,
        "mean_s_far": profile["switch_prob"]["far"],
        "profile": profile,
        "reliability": reliability(live.ravel(), labels.ravel()),
    }
    if pos_weight:
        fixed = unweighted(live.ravel(), pos_weight)
        report["ece_unweighted"] = calibration_error(fixed, labels.ravel())
    return report


def lag_means(values: np.ndarray, switch_times: np.ndarray) -> dict[int, float]:
    """Mean over episodes of a per-step series at t_s + lag, for lags in LAGS."""
    out = {}
    for tau in range(*LAGS):
        at = [v[ts + tau] for v, ts in zip(values, switch_times, strict=True)
              if 0 <= ts + tau < values.shape[1]]
        out[tau] = float(np.mean(at)) if at else None
    return out


def curve_rows(label: str, history: dict[str, Any]) -> list[dict[str, Any]]:
    """Per epoch and loss term: the mean over training batches and the value on the
    validation episodes."""
    terms = history.get("terms", {})
    rows = []
    for epoch, (train, val) in enumerate(zip(terms.get("train", []), terms.get("val", []),
                                             strict=True), start=1):
        for term in dict.fromkeys([*train, *val]):
            rows.append({"variant": label, "epoch": epoch, "term": term,
                         "train": train.get(term), "val": val.get(term)})
    return rows


def diagnose(
    registry: Registry,
    matrix: Matrix,
    domain_label: str,
    detectors: Sequence[str],
    seed: int = 0,
    training: dict[str, Any] | None = None,
    families: Sequence[str] = FAMILIES,
    pos_weights: Sequence[float] = POS_WEIGHTS,
    progress: Callable[[str], None] = lambda line: None,
) -> dict[str, list[dict[str, Any]]]:
    """Fit every variant (cached like the runner's fits, learning curves recorded) and report
    it on the matrix domain's training and validation episodes of `seed`. Returns tables:
    `variants` (one row each), `curves` (variant x epoch x term), `reliability` and
    `profile` (per series: its mean at each lag from t_s, and far from any change)."""
    import torch

    from regime.core.run.tasks import fitted_detector

    found = variants(registry, matrix, detectors, families, pos_weights)
    cells = _cells(registry, matrix, domain_label, found, seed, training or {})
    tolerance = matrix.calibration.tolerance
    out: dict[str, list[dict[str, Any]]] = {"variants": [], "curves": [], "reliability": [],
                                            "profile": []}
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as a runner worker: checkpoints identical to `regime run`'s
    try:
        for variant, cell in zip(found, cells, strict=True):
            started = time.perf_counter()
            detector, info, splits = fitted_detector(cell, curves=True)
            history = detector.history
            report = validation_report(detector, splits.val, tolerance,
                                       detector.config.switch_width, history.get("pos_weight"))
            row = _variant_row(variant, detector, report, started)
            out["variants"].append(row)
            out["curves"] += curve_rows(variant.label, history)
            out["reliability"] += [{"variant": variant.label, **r}
                                   for r in report["reliability"]]
            out["profile"] += [{"variant": variant.label, "series": name, **means}
                               for name, means in report["profile"].items()]
            progress(f"{variant.label}: area {row['area']:.3f}, detected "
                     f"{100 * row['detected']:.1f}% at ±{tolerance}, {row['seconds']} s")
    finally:
        torch.set_num_threads(threads)
    return out


def _variant_row(variant: Variant, detector: Any, report: dict[str, Any],
                 started: float) -> dict[str, Any]:
    """One `variants` row: the fit's size and switch weight, the switch term at the end of
    training and where the validation curves bottom out, then the validation report's
    scalar figures and the seconds since `started` (fit and report together)."""
    history = detector.history
    terms = history.get("terms", {})
    last_train = terms.get("train", [{}])[-1]
    val_curve = terms.get("val", [])
    val_totals = [v["total"] for v in val_curve]
    return {
        "variant": variant.label, "family": variant.family, "change": variant.change,
        "params": int(detector.parameter_count()),
        "pos_weight": history.get("pos_weight"),
        "epochs": len(val_curve),
        "train_switch": last_train.get("switch"),
        "val_switch": val_curve[-1].get("switch") if val_curve else None,
        "val_switch_min_epoch": (int(np.argmin([v.get("switch", np.inf)
                                                for v in val_curve])) + 1
                                 if val_curve else None),
        "val_total_min_epoch": int(np.argmin(val_totals)) + 1 if val_totals else None,
        **{k: v for k, v in report.items() if k not in ("profile", "reliability")},
        "seconds": round(time.perf_counter() - started, 1),
    }
