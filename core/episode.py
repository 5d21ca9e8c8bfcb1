"""The one episode loop every domain, detector and adapter runs through.

Per step t: the detector sees o_t and a^c_{t-1} (and Truth only if privileged, from
`truth_at`), the one alarm rule (core/detection.py `onset_mask`) turns s_t into onsets, the
adapter turns belief and alarm into the ego's strategy, and the environment advances. The
environment is stepped `horizon` times, so records hold t = 0..horizon (the last one only
reveals a^c_{horizon-1} for training targets); detectors, adapters and metrics see
t = 0..horizon-1.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from regime.core.detection import effective_warmup, onset_mask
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
    alarms: list[int] = field(default_factory=list)  # alarm onsets (detection.onset_mask)
    warmup: int = 0  # the effective warm-up (detection.effective_warmup)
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


def visible_step(t: int, delay: int | None) -> int:
    """The step whose partner type a privileged detector may know at t: t - delay (from 0),
    or always 0 (the episode's initial type) when delay is None."""
    return 0 if delay is None else max(t - delay, 0)


def truth_at(detector: Detector, type_at: Callable[[int], str], t: int) -> Truth | None:
    """What the detector receives as Truth at step t: None unless it is privileged, else the
    type of `visible_step(t, detector.truth_delay)`. The only place Truth is built, for live
    episodes and calibration alike; it never carries t_s."""
    if not detector.privileged:
        return None
    return Truth(type_at(visible_step(t, detector.truth_delay)), t)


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
        trace.warmup = effective_warmup(detector.warmup)
    else:
        strategy = dict(fixed_strategy or env.info.initial_weights())
    for t in range(horizon):
        if detector is not None:
            truth = truth_at(detector, schedule.type_at, t)
            output = detector.step(record.obs, record.partner_action, truth)
            trace.outputs.append(output)
            alarm = bool(onset_mask(trace.switch_probs(), threshold, trace.warmup)[t])
            if alarm:
                trace.alarms.append(t)
            strategy = adapter.step(output, alarm)
        trace.strategies.append(dict(strategy))
        record = env.step(strategy)
        trace.records.append(record)
    return trace
