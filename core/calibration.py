"""The one rule that turns a switch score into alarms: a threshold chosen on validation.

Every calibrated detector streams the validation episodes (never test ones); the threshold
maximising switch F1 at the calibration tolerance (docs/metrics.md) is kept. Ties go to the
highest threshold (fewest alarms).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from regime.core.dataset import EpisodeSet
from regime.core.detection import effective_warmup, onset_mask, switch_f1
from regime.core.episode import detector_step, truth_at
from regime.core.interfaces import Detector, EpisodeContext


def stream_scores(detector: Detector, data: EpisodeSet) -> np.ndarray:
    """s_t for every validation episode and step, fed exactly as in a live episode."""
    names = data.domain.partner_types
    scores = np.zeros(data.types.shape, dtype=float)
    prev = data.previous_actions()
    for n in range(len(data)):
        detector.reset(EpisodeContext(data.domain, data.horizon, int(data.seeds[n])))
        types = [names[int(k)] for k in data.types[n]]
        for t in range(data.horizon):
            action = None if t == 0 else prev[n, t]
            truth = truth_at(detector, types.__getitem__, t)
            output = detector_step(detector, data.domain, data.obs[n, t], action, truth, t, n)
            scores[n, t] = output.switch_prob
    return scores


def choose_threshold(
    scores: np.ndarray,
    change_times: list[list[int]],
    warmup: int,
    tolerance: int,
    candidates: int = 200,
) -> dict[str, Any]:
    """The F1-maximising threshold over candidate quantiles of the scores the alarm rule can
    act on (from the effective warm-up)."""
    start = effective_warmup(warmup)
    values = np.unique(np.quantile(scores[:, start:], np.linspace(0, 1, candidates)))
    best: dict[str, Any] = {"threshold": float(values[-1]) + 1e-9, "f1": -1.0}
    for threshold in values[::-1]:
        mask = onset_mask(scores, float(threshold), warmup)
        alarms = [np.flatnonzero(row).tolist() for row in mask]
        f1 = switch_f1(alarms, change_times, tolerance, warmup)["f1"]
        if np.isfinite(f1) and f1 > best["f1"]:
            best = {"threshold": float(threshold), "f1": float(f1)}
    best["tolerance"] = tolerance
    return best


def calibrate(detector: Detector, data: EpisodeSet, tolerance: int) -> dict[str, Any]:
    scores = stream_scores(detector, data)
    changes = [[int(c) for c in row if c >= 0] for row in data.change_times]
    return choose_threshold(scores, changes, detector.warmup, tolerance)
