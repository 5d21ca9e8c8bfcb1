"""The one definition of detection: every metric, table, plot and calibration reads these.

Inputs are what the store keeps per episode (alarm onsets, the scored change t_s, every change
time, the detector's warm-up, the horizon), so any tolerance k is recomputed without rerunning.
Paper Sec. "Metrics": a hard detection is an alarm within +-k steps of the true t_s; the
paper reports k = 5 (conventional) and k = 3 (operationally realistic). See docs/metrics.md.

Rules (one each):
- The alarm rule (`onset_mask`, for the episode loop, calibration and every score): an alarm
  is an upward crossing of the threshold by s_t, counted from the effective warm-up
  max(detector warm-up, MIN_WARMUP); a signal already above the threshold when the warm-up
  ends alarms at the warm-up step. MIN_WARMUP = 1 for every detector, learned or not: at
  t = 0 no partner action exists yet, so there is no evidence to alarm on.
- An alarm counts only at or after the effective warm-up (earlier alarms are not alarms).
- The detection of the scored change, t_det, is the first counted alarm at or after t_s - k.
  Counted alarms before t_s - k are false alarms, except those within +-k of another true
  change of the schedule (they detect that change instead).
- Hard detection at +-k: t_det exists and t_det <= t_s + k. A false alarm does not by itself
  make a miss: the onset rule re-arms after s_t falls back, and an ego that re-adapts on a
  later alarm inside the window has still caught the switch in time. False alarms are
  counted and reported on their own.
- Latency: t_det - t_s (it may be as low as -k). Without a detection the episode is censored
  at the horizon: latency = horizon - t_s, a lower bound on the true latency.
- Open-loop switch F1: counted alarms are matched one-to-one to true changes within +-k
  (a maximum matching); no change is added at t = 0, so an empty prediction scores 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

MIN_WARMUP = 1  # a^c_0, the first partner action, reaches a detector at t = 1


def effective_warmup(warmup: int) -> int:
    """The first step at which any detector may alarm: its own warm-up, never before t = 1."""
    return max(int(warmup), MIN_WARMUP)


def onset_mask(switch_probs: np.ndarray, threshold: float, warmup: int) -> np.ndarray:
    """The one alarm rule, along the last axis of s: True at each upward crossing of the
    threshold at or after the effective warm-up, and at the warm-up step itself when s is
    already above the threshold there."""
    above = np.asarray(switch_probs, dtype=float) >= threshold
    t = np.arange(above.shape[-1])
    start = effective_warmup(warmup)
    before = np.concatenate([np.zeros_like(above[..., :1]), above[..., :-1]], axis=-1)
    return above & (t >= start) & ((t == start) | ~before)


def is_onset(t: int, score: float, previous: float | None, threshold: float,
             warmup: int) -> bool:
    """`onset_mask` at step t from s_t and s_{t-1} alone (None at t = 0): the same rule in
    O(1) per step, for the episode loop, which would otherwise rescan every past score at
    every step (tests check it against `onset_mask`)."""
    start = effective_warmup(warmup)
    if t < start or not float(score) >= threshold:
        return False
    return t == start or previous is None or not float(previous) >= threshold


def alarm_onsets(switch_probs: np.ndarray, threshold: float, warmup: int) -> list[int]:
    """The steps `onset_mask` marks, for one episode's s_0..s_{H-1}."""
    return [int(t) for t in np.flatnonzero(onset_mask(switch_probs, threshold, warmup))]


def counted_alarms(alarms: Sequence[int], warmup: int = 0) -> list[int]:
    """Alarm onsets at or after the effective warm-up, sorted."""
    start = effective_warmup(warmup)
    return sorted(int(a) for a in alarms if a >= start)


def detection_time(
    alarms: Sequence[int], switch_time: int, tolerance: int, warmup: int = 0
) -> int | None:
    """t_det: the first counted alarm at or after t_s - k; None when there is none."""
    for a in counted_alarms(alarms, warmup):
        if a >= switch_time - tolerance:
            return a
    return None


def false_alarms(
    alarms: Sequence[int],
    switch_time: int,
    tolerance: int,
    warmup: int = 0,
    change_times: Sequence[int] = (),
) -> list[int]:
    """Counted alarms before t_s - k that are not within +-k of another true change."""
    others = [c for c in change_times if c != switch_time]
    return [
        a
        for a in counted_alarms(alarms, warmup)
        if a < switch_time - tolerance and all(abs(a - c) > tolerance for c in others)
    ]


@dataclass(frozen=True)
class Detection:
    """How one episode's alarms score against its scored change at tolerance k."""

    t_det: int | None
    detected: bool  # hard detection at +-k
    latency: float  # t_det - t_s, censored at horizon - t_s without a detection
    censored: bool  # no detection at all: latency is a lower bound
    false_alarms: int


def score_episode(
    alarms: Sequence[int],
    switch_time: int,
    horizon: int,
    tolerance: int,
    warmup: int = 0,
    change_times: Sequence[int] = (),
) -> Detection:
    t_det = detection_time(alarms, switch_time, tolerance, warmup)
    detected = t_det is not None and t_det <= switch_time + tolerance
    censored = t_det is None
    latency = float(horizon - switch_time) if censored else float(t_det - switch_time)
    n_false = len(false_alarms(alarms, switch_time, tolerance, warmup, change_times))
    return Detection(t_det, detected, latency, censored, n_false)


@dataclass(frozen=True)
class SwitchCounts:
    """True positives, false positives, false negatives of matched alarms vs changes."""

    tp: int = 0
    fp: int = 0
    fn: int = 0

    def __add__(self, other: SwitchCounts) -> SwitchCounts:
        return SwitchCounts(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn)

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else float("nan")

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else float("nan")

    @property
    def f1(self) -> float:
        """2TP / (2TP + FP + FN); NaN when there is neither a change nor an alarm."""
        denom = 2 * self.tp + self.fp + self.fn
        return 2 * self.tp / denom if denom else float("nan")


def match_switches(
    alarms: Sequence[int], change_times: Sequence[int], tolerance: int, warmup: int = 0
) -> SwitchCounts:
    """One-to-one maximum matching of counted alarms to true changes within +-k.

    Every change's window [c - k, c + k] has the same width, so scanning changes in time
    order and giving each the earliest unmatched alarm in its window is a maximum matching
    (an exchange argument: a later alarm is never more useful to an earlier change).
    """
    found = counted_alarms(alarms, warmup)
    used = [False] * len(found)
    tp = 0
    for c in sorted(change_times):
        for i, a in enumerate(found):
            if not used[i] and c - tolerance <= a <= c + tolerance:
                used[i] = True
                tp += 1
                break
    return SwitchCounts(tp=tp, fp=len(found) - tp, fn=len(change_times) - tp)


def switch_f1(
    alarms: Sequence[Sequence[int]],
    change_times: Sequence[Sequence[int]],
    tolerance: int,
    warmup: int | Sequence[int] = 0,
) -> dict[str, float]:
    """Micro-averaged switch F1 over episodes (alarms[i] against change_times[i]).

    Returns f1, precision, recall and the pooled tp / fp / fn counts.
    """
    warmups = [int(warmup)] * len(alarms) if np.ndim(warmup) == 0 else list(warmup)
    total = SwitchCounts()
    for found, changes, w in zip(alarms, change_times, warmups, strict=True):
        total = total + match_switches(found, changes, tolerance, w)
    return {
        "f1": total.f1,
        "precision": total.precision,
        "recall": total.recall,
        "tp": float(total.tp),
        "fp": float(total.fp),
        "fn": float(total.fn),
    }


# ----------------------------------------------------------------------------- threshold-free


@dataclass(frozen=True)
class OperatingCurve:
    """Hard detection at +-k against false alarms per episode at every threshold of a set of
    open-loop episodes (`operating_curve`): thresholds descending from +inf (no alarm), with
    the detection rate and mean false alarms per episode of the one alarm rule at each."""

    thresholds: np.ndarray
    detection: np.ndarray  # hard detection rate at +-k
    false_alarms: np.ndarray  # false alarms per episode
    episodes: int

    def best_detection(self, budget: float | np.ndarray) -> np.ndarray:
        """The highest detection rate of any threshold with at most `budget` false alarms
        per episode: the curve's upper envelope, a non-decreasing step function of the
        budget (lowering a threshold can merge alarms or move one out of the window, so the
        raw curve need not be monotone)."""
        order = np.argsort(self.false_alarms, kind="stable")
        fa, best = self.false_alarms[order], np.maximum.accumulate(self.detection[order])
        index = np.searchsorted(fa, np.asarray(budget, dtype=float), side="right") - 1
        return np.where(index >= 0, best[np.maximum(index, 0)], 0.0)

    def area(self, max_false_alarms: float = 1.0) -> float:
        """The envelope's mean over budgets in [0, max_false_alarms]: 1 for a detector that
        catches every switch within +-k without a false alarm, 0 for one that catches none
        at that budget."""
        if max_false_alarms <= 0:
            raise ValueError(f"max_false_alarms must be > 0; got {max_false_alarms}")
        steps = np.unique(np.concatenate([[0.0], self.false_alarms[
            self.false_alarms < max_false_alarms]]))
        widths = np.diff(np.append(steps, max_false_alarms))
        return float(np.sum(self.best_detection(steps) * widths) / max_false_alarms)


def _interval_union(lows: np.ndarray, highs: np.ndarray) -> tuple[list[float], list[float]]:
    """The union of intervals (low, high] as disjoint intervals."""
    merged_lo: list[float] = []
    merged_hi: list[float] = []
    for lo, hi in sorted(zip(lows.tolist(), highs.tolist(), strict=True)):
        if merged_hi and lo <= merged_hi[-1]:
            merged_hi[-1] = max(merged_hi[-1], hi)
        else:
            merged_lo.append(lo)
            merged_hi.append(hi)
    return merged_lo, merged_hi


def operating_curve(
    scores: np.ndarray,
    switch_times: Sequence[int],
    change_times: Sequence[Sequence[int]],
    tolerance: int,
    warmup: int = 0,
) -> OperatingCurve:
    """Detection at +-k and false alarms per episode (`score_episode`'s definitions, the one
    alarm rule `onset_mask`) at every threshold, exactly, for episodes' switch scores
    (N, H). An onset at step t exists for exactly the thresholds in (s_{t-1}, s_t] (from the
    effective warm-up on, where the lower end is -inf), so false alarms are a sum and
    detection a union of such intervals, evaluated at every distinct score."""
    scores = np.asarray(scores, dtype=float)
    n, horizon = scores.shape
    start = effective_warmup(warmup)
    t = np.arange(horizon)
    low = np.concatenate([np.full((n, 1), -np.inf), scores[:, :-1]], axis=1)
    low[:, min(start, horizon - 1)] = -np.inf  # harmless past the horizon: nothing is live
    live = (t >= start)[None, :] & (low < scores)
    ts = np.asarray(switch_times, dtype=int)[:, None]
    window = live & (t >= ts - tolerance) & (t <= ts + tolerance)
    eligible = live & (t < ts - tolerance)
    for i, changes in enumerate(change_times):
        for c in changes:
            if c != switch_times[i]:
                eligible[i] &= np.abs(t - c) > tolerance
    fa_low, fa_high = np.sort(low[eligible]), np.sort(scores[eligible])
    det_low: list[float] = []
    det_high: list[float] = []
    for i in range(n):
        lo, hi = _interval_union(low[i][window[i]], scores[i][window[i]])
        det_low += lo
        det_high += hi
    d_low, d_high = np.sort(det_low), np.sort(det_high)
    thresholds = np.concatenate([[np.inf], np.unique(scores[:, start:])[::-1]])

    def inside(lows: np.ndarray, highs: np.ndarray) -> np.ndarray:  # intervals holding each
        return (np.searchsorted(lows, thresholds, side="left")
                - np.searchsorted(highs, thresholds, side="left"))

    return OperatingCurve(thresholds, inside(d_low, d_high) / n,
                          inside(fa_low, fa_high) / n, n)
