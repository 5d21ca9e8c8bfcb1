"""The one alarm rule (core/detection.py): no alarm before a partner action exists, the same
for every detector, and the episode loop, calibration and scoring agree on it."""

from __future__ import annotations

import numpy as np
import pytest
from kit import build_untrained

from regime import Detector, DetectorOutput, Schedule
from regime.core.calibration import choose_threshold
from regime.core.detection import (
    MIN_WARMUP,
    alarm_onsets,
    counted_alarms,
    effective_warmup,
    is_onset,
    onset_mask,
    score_episode,
)
from regime.core.episode import run_episode
from regime.core.factory import make_adapter, make_environment, make_plugin
from regime.core.registry import load_registry

REGISTRY = load_registry()


class Scripted(Detector):
    """Streams a fixed switch score per step (a detector whose alarms are known in advance)."""

    name = "scripted"

    def __init__(self, scores, domain, warmup: int = 0) -> None:
        super().__init__(None, domain)
        self.scores, self.warmup = list(scores), warmup

    def reset(self, context) -> None:
        self.t = 0
        self.k = len(context.domain.partner_types)

    def step(self, obs, partner_action, truth=None) -> DetectorOutput:
        s = self.scores[self.t]
        self.t += 1
        return DetectorOutput(switch_prob=s, type_probs=np.full(self.k, 1.0 / self.k))


@pytest.fixture(scope="module")
def env():
    partners = sorted(REGISTRY.names("partner", domain="overcooked"))
    env = make_environment({"name": "overcooked", "partners": partners,
                            "options": {"layout": "cramped_room"}}, REGISTRY)
    yield env
    env.close()


def play(env, detector, horizon: int, threshold: float):
    schedule = Schedule((("cooperative", 0), ("lazy", 12)))
    adapter = make_adapter({"name": "belief", "params": {}}, REGISTRY, env.info)
    return run_episode(env, schedule, 3, horizon, detector=detector, adapter=adapter,
                       threshold=threshold)


def test_no_alarm_before_the_first_partner_action():
    assert MIN_WARMUP == 1 and effective_warmup(0) == 1 and effective_warmup(4) == 4
    s = np.array([0.9, 0.9, 0.1, 0.8, 0.8, 0.2, 0.7])
    assert alarm_onsets(s, 0.5, 0) == [1, 3, 6]  # above at t = 0: the alarm waits for t = 1
    assert alarm_onsets(s, 0.5, 4) == [4, 6]  # still above when a longer warm-up ends
    assert alarm_onsets(np.array([0.9, 0.1, 0.1]), 0.5, 0) == []
    # batched over episodes, the same rule
    batch = np.stack([s, s[::-1]])
    assert [np.flatnonzero(r).tolist() for r in onset_mask(batch, 0.5, 0)] == [
        alarm_onsets(s, 0.5, 0), alarm_onsets(s[::-1], 0.5, 0)]
    # stored alarms from before the rule (warm-up 0, an alarm at t = 0) are not counted
    assert counted_alarms([0, 5], 0) == [5]
    assert score_episode([0], 2, 20, 3, 0).t_det is None


def test_episode_loop_uses_the_alarm_rule(env):
    rng = np.random.default_rng(0)
    scores = rng.random(40)
    scores[0] = 1.0  # an alarm at t = 0 would be a spurious one
    for warmup in (0, 3):
        trace = play(env, Scripted(scores, env.info, warmup), 40, 0.6)
        assert trace.warmup == effective_warmup(warmup)
        assert trace.alarms == alarm_onsets(scores, 0.6, warmup)
        assert trace.alarms and trace.alarms[0] >= 1


def test_learned_detectors_obey_the_same_warm_up(env, tmp_path):
    """An untrained GRU (warm-up 0) with a threshold below all of its scores: its signal is
    above the threshold from t = 0, and its first alarm is at t = 1, as for any detector."""
    det = build_untrained("gru", env.info, tmp_path)
    assert det.warmup == 0
    trace = play(env, det, 15, 0.0)
    assert trace.alarms == [1]


def test_calibration_ignores_steps_before_the_warm_up():
    """A score that is high only at t = 0 cannot become the threshold nor an alarm."""
    scores = np.full((4, 30), 0.1)
    scores[:, 0] = 5.0
    scores[:, 16] = 0.9  # one step after each change at t = 15
    result = choose_threshold(scores, [[15]] * 4, warmup=0, tolerance=3)
    assert result["threshold"] < 5.0 and result["f1"] == 1.0


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_oracle_alarms_delay_steps_after_each_change(env, delay):
    """The Oracle's Truth is the type of step t - delay (truth_at), so it alarms at t_s + delay
    and names the new type from then on."""
    oracle = make_plugin("detector", {"name": "oracle", "params": {"delay": delay}}, REGISTRY,
                         env.info)
    trace = play(env, oracle, 30, 0.5)
    assert trace.alarms == [12 + delay]
    lazy = env.info.type_index("lazy")
    assert [int(np.argmax(o.type_probs)) == lazy for o in trace.outputs] == [
        t >= 12 + delay for t in range(30)]


def test_stepwise_onset_equals_the_mask_rule():
    """The episode loop's O(1) `is_onset` marks exactly the steps `onset_mask` marks, at every
    warm-up, with scores on the threshold itself and float32 scores."""
    rng = np.random.default_rng(1)
    for trial in range(200):
        horizon = int(rng.integers(1, 30))
        scores = rng.choice([0.2, 0.5, 0.8], size=horizon).astype(
            np.float32 if trial % 2 else float)
        warmup = int(rng.integers(0, 6))
        stepwise = [t for t in range(horizon)
                    if is_onset(t, scores[t], scores[t - 1] if t else None, 0.5, warmup)]
        assert stepwise == alarm_onsets(scores, 0.5, warmup)
