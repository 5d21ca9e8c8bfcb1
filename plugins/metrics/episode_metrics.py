"""Per-episode metrics the runner stores with each episode (paper Sec. "Metrics").

Timing convention (core/interfaces.py): the partner's first new-type action a^c_{t_s} is
applied during step t_s, so the first state it can affect is record t_s + 1. "After t_s"
therefore means t > t_s; "before" means t <= t_s. Metrics see t = 0..horizon-1
(EpisodeTrace.signal). A metric whose signal the domain does not report returns nothing.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from regime import EmptyConfig, Metric, PluginConfig

# Paper Sec. "Metrics": collisions are end-effector proximity events below 0.1 m; close range
# is below 0.15 m (1.5x the collision threshold).
COLLISION_M = 0.10
CLOSE_RANGE_M = 0.15


def entries(inside: np.ndarray) -> np.ndarray:
    """Steps where a boolean zone indicator turns on (an event is an entry into the zone)."""
    inside = np.asarray(inside, dtype=bool)
    before = np.concatenate([[False], inside[:-1]])
    return np.flatnonzero(inside & ~before)


class _Configured(Metric):
    Config: ClassVar[type[PluginConfig]]

    def __init__(self, config: PluginConfig | None = None) -> None:
        self.config = config or self.Config()


class CollisionConfig(PluginConfig):
    threshold_m: float = Field(default=COLLISION_M, gt=0)
    signal: str = "ee_distance"


class Collisions(_Configured):
    """Collision events (entries below 0.10 m end-effector distance): post-switch and total."""

    name = "collisions"
    Config = CollisionConfig

    def episode(self, episode: Any) -> dict[str, float]:
        distance = episode.signal(self.config.signal)
        if np.all(np.isnan(distance)):
            return {}
        events = entries(distance < self.config.threshold_m)
        t_s = episode.switch_time
        return {
            "post_switch_collisions": float(np.sum(events > t_s)),
            "pre_switch_collisions": float(np.sum(events <= t_s)),
            "total_collisions": float(len(events)),
        }


class CloseRangeConfig(PluginConfig):
    threshold_m: float = Field(default=CLOSE_RANGE_M, gt=0)
    signal: str = "ee_distance"


class CloseRange(_Configured):
    """Close-range time CRT: post-switch steps with end-effector distance below 0.15 m."""

    name = "close-range"
    Config = CloseRangeConfig

    def episode(self, episode: Any) -> dict[str, float]:
        distance = episode.signal(self.config.signal)
        if np.all(np.isnan(distance)):
            return {}
        close = distance < self.config.threshold_m
        t = np.arange(len(close))
        return {
            "crt": float(np.sum(close & (t > episode.switch_time))),
            "close_range_total": float(np.sum(close)),
        }


class TaskCountConfig(PluginConfig):
    signal: str = "placements"  # a cumulative task counter the domain reports at every record


class TaskCount(_Configured):
    """Task progress under every strategy: the final value of a cumulative counter (ManiSkill
    placements) and the part of it achieved after the switch (steps t > t_s)."""

    name = "task-count"
    Config = TaskCountConfig

    def episode(self, episode: Any) -> dict[str, float]:
        name = self.config.signal
        last = episode.records[episode.horizon].signals.get(name)
        at_switch = episode.records[episode.switch_time + 1].signals.get(name)
        if last is None or at_switch is None:
            return {}
        return {name: float(last), f"{name}_post": float(last - at_switch)}


# N for strategy-correctness: 20 steps = 1 s at ManiSkill's 20 Hz, about twice the paper's mean
# detection latencies (9.4-12.5 steps, Table "Closed-loop performance"); docs/metrics.md
STRATEGY_WITHIN = 20


class StrategyConfig(PluginConfig):
    within: int = Field(default=STRATEGY_WITHIN, ge=1)  # N: steps after t_s


class StrategyCorrectness(_Configured):
    """Whether the ego ends on the strategy that suits the partner's type (the domain's
    strategy_of_type) at t_s + N, and how many steps after t_s it got onto it for good."""

    name = "strategy-correctness"
    Config = StrategyConfig

    def episode(self, episode: Any) -> dict[str, float]:
        domain = getattr(episode, "domain", None)
        if domain is None or not episode.strategies:
            return {}
        t_s = episode.switch_time
        end = min(t_s + self.config.within, len(episode.strategies) - 1)
        if end <= t_s:
            return {}
        right = []
        for t in range(t_s + 1, end + 1):
            weights = episode.strategies[t]
            on = max(domain.strategies, key=lambda s: weights.get(s, 0.0))  # ties: first
            right.append(on == domain.strategy_of_type.get(episode.schedule.type_at(t)))
        if not right[-1]:
            return {"strategy_correct": 0.0, "strategy_latency": float("nan")}
        wrong = [k for k, ok in enumerate(right) if not ok]
        onset = wrong[-1] + 1 if wrong else 0  # index into t_s + 1 .. end
        return {"strategy_correct": 1.0, "strategy_latency": float(onset + 1)}


class SoupsConfig(PluginConfig):
    soups_signal: str = "soups"  # soups delivered at a step
    reward_signal: str = "reward"  # the game's sparse reward at a step


class Soups(_Configured):
    """Soups delivered (and reward) before and after the scored change (Overcooked)."""

    name = "soups"
    Config = SoupsConfig

    def episode(self, episode: Any) -> dict[str, float]:
        out: dict[str, float] = {}
        for prefix, name in (("soups", self.config.soups_signal),
                             ("reward", self.config.reward_signal)):
            values = episode.signal(name)
            if np.all(np.isnan(values)):
                continue
            values = np.nan_to_num(values)
            t = np.arange(len(values))
            out[f"{prefix}_before"] = float(values[t <= episode.switch_time].sum())
            out[f"{prefix}_after"] = float(values[t > episode.switch_time].sum())
            out[f"{prefix}_total"] = float(values.sum())
        return out


def partner_types_of(episode: Any) -> tuple[str, ...] | None:
    """The order of DetectorOutput.type_probs: the domain's partner types, if the trace says."""
    domain = getattr(episode, "domain", None)
    types = tuple(domain.partner_types) if domain is not None else ()
    return types or None


class TypeAccuracy(_Configured):
    """argmax p(theta_t) against the true type at t: overall and after the switch (t > t_s)."""

    name = "type-accuracy"
    Config = EmptyConfig

    def episode(self, episode: Any) -> dict[str, float]:
        types = partner_types_of(episode)
        if types is None or not episode.outputs:
            return {}
        pred = np.array([types[int(np.argmax(o.type_probs))] for o in episode.outputs])
        truth = np.array([r.partner_type for r in episode.records[: len(pred)]])
        correct = pred == truth
        # steps whose true type is no partner type (e.g. Overcooked's shared warm-up) are skipped
        typed = np.isin(truth, types)
        post = typed & (np.arange(len(pred)) > episode.switch_time)
        if not typed.any():
            return {}
        return {
            "type_accuracy": float(correct[typed].mean()),
            "type_accuracy_post": float(correct[post].mean()) if post.any() else float("nan"),
        }
