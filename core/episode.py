"""The one episode loop every domain, detector and adapter runs through.

Per step t: the detector sees o_t and a^c_{t-1} (and Truth only if privileged, from
`truth_at`), the one alarm rule (core/detection.py `onset_mask`, applied step by step by
`is_onset`) turns s_t into onsets, the adapter turns belief and alarm into the ego's
strategy, and the environment advances. The
environment is stepped `horizon` times, so records hold t = 0..horizon (the last one only
reveals a^c_{horizon-1} for training targets); detectors, adapters and metrics see
t = 0..horizon-1.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from regime.core.detection import effective_warmup, is_onset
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
    if delay is not None and delay < 0:
        raise ValueError(f"truth delay must be None or >= 0; got {delay}: the type of a "
                         "step still to come")
    return 0 if delay is None else max(t - delay, 0)


class StepError(Exception):
    """A detector step that raised or returned an invalid output, with where it happened
    (`episode` indexes the episode set being streamed, `t` the step)."""

    def __init__(self, episode: int, t: int, cause: str) -> None:
        super().__init__(f"step {t}: {cause}")
        self.episode, self.t, self.cause = episode, t, cause


SUM_TOLERANCE = 1e-4  # |sum(type_probs) - 1|; float32 softmax errs by ~1e-7


def output_problem(output: Any, domain: DomainInfo) -> str | None:
    """Why a step's output cannot be used, or None: a finite switch score, a probability
    vector over the domain's partner types, and an action prediction of the domain's shape
    when there is one. A NaN score would otherwise be stored as "never alarms", and a type
    vector of the wrong length would make the adapter pick a wrong strategy."""
    if not isinstance(output, DetectorOutput):
        return f"returned {type(output).__name__}; expected a DetectorOutput"
    try:
        score = float(output.switch_prob)
    except (TypeError, ValueError):
        return f"switch_prob {output.switch_prob!r} is not a number"
    if not math.isfinite(score):
        return f"switch_prob is {score}; expected a finite number"
    k = len(domain.partner_types)
    try:
        probs = np.asarray(output.type_probs, dtype=float)
    except (TypeError, ValueError):
        return f"type_probs {output.type_probs!r} is not a vector of numbers"
    if probs.shape != (k,):
        return (f"type_probs has shape {probs.shape}; expected ({k},), one probability per "
                f"partner type {list(domain.partner_types)}")
    values = probs.tolist()  # a few entries: Python's checks are cheaper than numpy's
    if not all(map(math.isfinite, values)):
        return f"type_probs {values} is not finite"
    if min(values, default=0.0) < -SUM_TOLERANCE or abs(probs.sum() - 1.0) > SUM_TOLERANCE:
        return f"type_probs {values} is not a probability vector (sum {probs.sum():.6g})"
    if output.action_pred is not None:
        try:
            pred = np.asarray(output.action_pred, dtype=float)
        except (TypeError, ValueError):
            return "action_pred is not a vector of numbers"
        if pred.shape != (domain.action_dim,):
            return f"action_pred has shape {pred.shape}; expected ({domain.action_dim},)"
        if not all(map(math.isfinite, pred.tolist())):
            return "action_pred is not finite"
    return None


def detector_step(
    detector: Detector, domain: DomainInfo, obs: np.ndarray, partner_action: Any,
    truth: Truth | None, t: int, episode: int,
) -> DetectorOutput:
    """One detector step, its output checked; any failure becomes a StepError saying where.
    Every live episode and every calibration stream steps detectors through here."""
    try:
        output = detector.step(obs, partner_action, truth)
    except Exception as exc:
        raise StepError(episode, t, f"{type(exc).__name__}: {exc}") from exc
    problem = output_problem(output, domain)
    if problem is not None:
        raise StepError(episode, t, problem)
    return output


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
    previous = None  # s_{t-1}
    for t in range(horizon):
        if detector is not None:
            truth = truth_at(detector, schedule.type_at, t)
            output = detector_step(detector, env.info, record.obs, record.partner_action,
                                   truth, t, index)
            trace.outputs.append(output)
            alarm = is_onset(t, output.switch_prob, previous, threshold, trace.warmup)
            previous = output.switch_prob
            if alarm:
                trace.alarms.append(t)
            strategy = adapter.step(output, alarm)
        trace.strategies.append(dict(strategy))
        record = env.step(strategy)
        trace.records.append(record)
    return trace
