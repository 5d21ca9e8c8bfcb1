"""The threshold-free view: hard detection against false alarms per episode as the threshold
sweeps (core/detection.py operating_curve), on hand-made scores whose curves are known and
against the one detection definition applied threshold by threshold."""

from __future__ import annotations

import numpy as np
import pytest

from regime.core.detection import alarm_onsets, operating_curve, score_episode

H = 60


def episode(spikes: dict[int, float]) -> np.ndarray:
    s = np.zeros(H)
    for t, v in spikes.items():
        s[t] = v
    return s


def brute_force(scores, switch_times, changes, k, warmup, threshold):
    hits = [score_episode(alarm_onsets(s, threshold, warmup), ts, H, k, warmup, ch)
            for s, ts, ch in zip(scores, switch_times, changes, strict=True)]
    return (np.mean([h.detected for h in hits]), np.mean([h.false_alarms for h in hits]))


def test_a_perfect_detector_has_area_one_and_no_detector_area_zero():
    perfect = operating_curve(np.stack([episode({31: 0.8}), episode({41: 0.3})]),
                              [30, 40], [[30], [40]], 3)
    assert perfect.best_detection(0.0) == 1.0 and perfect.area() == 1.0
    silent = operating_curve(np.zeros((2, H)), [30, 40], [[30], [40]], 3)
    assert silent.area() == 0.0
    assert silent.false_alarms.max() == 1.0  # threshold 0: one onset at the warm-up step


def test_known_curve_of_two_episodes():
    # A: a clean hit at 0.8. B: a false alarm at 0.7 (t = 10) and a hit at 0.5.
    scores = np.stack([episode({31: 0.8}), episode({10: 0.7, 41: 0.5})])
    curve = operating_curve(scores, [30, 40], [[30], [40]], 3)
    points = dict(zip(curve.thresholds.tolist(), zip(curve.detection.tolist(),
                                                     curve.false_alarms.tolist(), strict=True),
                      strict=True))
    assert points[np.inf] == (0.0, 0.0)
    assert points[0.8] == (0.5, 0.0)
    assert points[0.7] == (0.5, 0.5)
    assert points[0.5] == (1.0, 0.5)
    np.testing.assert_array_equal(curve.best_detection([0, 0.49, 0.5, 2]), [0.5, 0.5, 1, 1])
    assert curve.area(1.0) == pytest.approx(0.5 * 0.5 + 0.5 * 1.0)
    assert curve.area(0.25) == pytest.approx(0.5)


def test_a_false_alarm_in_every_episode_before_any_hit():
    # the false alarm outranks the hit: detection needs one false alarm per episode
    curve = operating_curve(np.stack([episode({10: 0.9, 31: 0.6})]), [30], [[30]], 3)
    assert curve.best_detection(0.99) == 0.0 and curve.best_detection(1.0) == 1.0
    assert curve.area(1.0) == 0.0
    assert curve.area(2.0) == pytest.approx(0.5)


def test_a_signal_already_high_before_the_window_misses_at_low_thresholds():
    # s rises at t = 24 and stays up through the switch: at threshold 0.4 the onset is a false
    # alarm and nothing crosses inside the window; at 0.7 only the later step crosses
    s = episode({})
    s[24:40] = 0.5
    s[32] = 0.8
    curve = operating_curve(s[None], [30], [[30]], 3)
    point = dict(zip(curve.thresholds.tolist(), curve.detection.tolist(), strict=True))
    assert point[0.8] == 1.0 and point[0.5] == 0.0
    assert not np.all(np.diff(curve.detection) >= 0)  # the raw curve is not monotone
    assert np.all(np.diff(curve.best_detection(np.linspace(0, 2, 41))) >= 0)


@pytest.mark.parametrize("warmup", [0, 4])
def test_every_point_equals_the_detection_definition(warmup):
    rng = np.random.default_rng(7)
    n, k = 12, 3
    scores = np.round(rng.random((n, H)) ** 4, 2)  # ties, plateaus and crossings
    switch_times = rng.integers(15, 45, n)
    changes = [[int(ts)] if i % 3 else [int(ts) - 12, int(ts)]  # some with a second change
               for i, ts in enumerate(switch_times)]
    curve = operating_curve(scores, switch_times, changes, k, warmup)
    assert curve.thresholds[0] == np.inf and np.all(np.diff(curve.thresholds) < 0)
    for threshold, det, fa in zip(curve.thresholds[1:], curve.detection[1:],
                                  curve.false_alarms[1:], strict=True):
        assert (det, fa) == pytest.approx(
            brute_force(scores, switch_times, changes, k, warmup, threshold))
    # between consecutive distinct scores nothing changes
    mid = (curve.thresholds[2:] + curve.thresholds[1:-1]) / 2
    for threshold, det, fa in zip(mid, curve.detection[1:-1], curve.false_alarms[1:-1],
                                  strict=True):
        assert (det, fa) == pytest.approx(
            brute_force(scores, switch_times, changes, k, warmup, threshold))


def test_area_needs_a_positive_budget():
    curve = operating_curve(np.zeros((1, H)), [30], [[30]], 3)
    with pytest.raises(ValueError, match="max_false_alarms"):
        curve.area(0)
