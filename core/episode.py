"""The one episode loop every domain, detector and adapter runs through.

Per step t: the detector sees o_t and a^c_{t-1} (and Truth only if privileged), the alarm
rule turns s_t into onsets, the adapter turns belief and alarm into the ego's strategy, and
the environment advances. The environment is stepped `horizon` times, so records hold
t = 0..horizon (the last one only reveals a^c_{horizon-1} for training targets); detectors,
adapters and metrics see t = 0..horizon-1.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from regime.core.interfaces import (
    Adapter,
    Detector,
    DetectorOutput,
    DomainInfo,
    Environment,
    EpisodeContext,
    Schedule,
    StepRecord,
    Truth,
)


@dataclass
class EpisodeTrace:
    index: int
    seed: int
    schedule: Schedule
    horizon: int
    records: list[StepRecord]  # t = 0..horizon
    outputs: list[DetectorOutput] = field(default_factory=list)  # t = 0..horizon-1
    strategies: list[dict[str, float]] = field(default_factory=list)
    alarms: list[int] = field(default_factory=list)  # alarm onsets, see alarm_onsets()
    warmup: int = 0
    threshold: float = 0.5
    domain: DomainInfo | None = None  # the order of DetectorOutput.type_probs

    @property
    def switch_time(self) -> int:
        return self.schedule.switch_time

    def signal(self, name: str) -> np.ndarray:
        """A domain signal over t = 0..horizon-1 (NaN where a step did not report it)."""
        return np.array(
            [r.signals.get(name, np.nan) for r in self.records[: self.horizon]], dtype=float
        )

    def partner_actions(self) -> np.ndarray:
        """a^c_t for t = 0..horizon-1 (taken from the record that follows each step)."""
        return np.stack([np.asarray(r.partner_action) for r in self.records[1 : self.horizon + 1]])

    def switch_probs(self) -> np.ndarray:
        return np.array([o.switch_prob for o in self.outputs], dtype=float)


def alarm_onsets(switch_probs: np.ndarray, threshold: float, warmup: int) -> list[int]:
    """Steps where s_t reaches the threshold from below, counting from the warm-up.

    This is the one alarm rule for every detector: an alarm is an upward crossing; a signal
    already above the threshold when the warm-up ends alarms at the warm-up step.
    """
    above = np.asarray(switch_probs) >= threshold
    onsets = []
    for t in range(warmup, len(above)):
        if above[t] and (t == warmup or not above[t - 1]):
            onsets.append(t)
    return onsets


def run_episode(
    env: Environment,
    schedule: Schedule,
    seed: int,
    horizon: int,
    index: int = 0,
    detector: Detector | None = None,
    adapter: Adapter | None = None,
    threshold: float = 0.5,
    fixed_strategy: Mapping[str, float] | None = None,
) -> EpisodeTrace:
    """Play one episode. Without a detector the ego keeps `fixed_strategy`, by default the
    domain's initial strategy (open loop, as in training and validation data)."""
    record = env.reset(seed, schedule, horizon)
    trace = EpisodeTrace(
        index, seed, schedule, horizon, [record], threshold=threshold, domain=env.info
    )
    if detector is not None:
        assert adapter is not None, "a closed-loop episode needs an adapter"
        detector.reset(EpisodeContext(env.info, horizon, seed))
        strategy = adapter.reset()
        trace.warmup = detector.warmup
    else:
        strategy = dict(fixed_strategy or env.info.initial_weights())
    previous = -np.inf
    for t in range(horizon):
        if detector is not None:
            truth = None
            if detector.privileged:
                truth = Truth(record.partner_type, schedule.switch_time, t)
            output = detector.step(record.obs, record.partner_action, truth)
            s = float(output.switch_prob)
            alarm = t >= detector.warmup and s >= threshold and (
                t == detector.warmup or previous < threshold
            )
            previous = s
            if alarm:
                trace.alarms.append(t)
            trace.outputs.append(output)
            strategy = adapter.step(output, alarm)
        trace.strategies.append(dict(strategy))
        record = env.step(strategy)
        trace.records.append(record)
    return trace
