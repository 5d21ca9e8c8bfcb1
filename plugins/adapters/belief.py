"""Map partner types to ego strategies, revising on alarms, hard or blended.

mode "switch": on each alarm the ego adopts the strategy of the most probable type
(the Oracle's instantaneous switch). mode "blend": after the first alarm the strategy
weights follow the type distribution, smoothed by an EMA (`smoothing`), which revises the
ego's behaviour gradually (paper Sec. "Adaptation quality": smooth belief revision).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from regime import Adapter, DetectorOutput, DomainInfo
from regime.core.interfaces import PluginConfig


class BeliefConfig(PluginConfig):
    mode: Literal["switch", "blend"] = "switch"
    smoothing: float = Field(default=0.0, ge=0.0, lt=1.0)  # EMA weight on the old strategy
    strategy_of_type: dict[str, str] | None = None  # override the domain's default mapping


class BeliefAdapter(Adapter):
    name = "belief"
    Config = BeliefConfig

    @classmethod
    def check(cls, config: BeliefConfig, domain: DomainInfo) -> list[tuple[tuple[str, ...], str]]:
        """An overriding mapping covers every partner type with one of the domain's
        strategies (the ego looks a type up at every alarm)."""
        mapping = config.strategy_of_type
        if mapping is None:
            return []
        problems = []
        missing = [t for t in domain.partner_types if t not in mapping]
        if missing:
            problems.append((("strategy_of_type",), f"no strategy for partner types {missing}; "
                             f"expected one for each of {list(domain.partner_types)}"))
        for partner_type, strategy in mapping.items():
            if partner_type not in domain.partner_types:
                problems.append((("strategy_of_type", partner_type), "unknown partner type; "
                                 f"expected one of {list(domain.partner_types)}"))
            elif strategy not in domain.strategies:
                problems.append((("strategy_of_type", partner_type), "expected one of "
                                 f"{list(domain.strategies)}; got {strategy!r}"))
        return problems

    def _strategy_of(self, partner_type: str) -> str:
        mapping = self.config.strategy_of_type or self.domain.strategy_of_type
        return mapping[partner_type]

    def _weights_of(self, type_probs: np.ndarray) -> dict[str, float]:
        weights = dict.fromkeys(self.domain.strategies, 0.0)
        for p, partner_type in zip(type_probs, self.domain.partner_types, strict=True):
            weights[self._strategy_of(partner_type)] += float(p)
        total = sum(weights.values()) or 1.0
        return {k: v / total for k, v in weights.items()}

    def reset(self, initial_type: str) -> dict[str, float]:
        self.engaged = False
        self.current = {s: 0.0 for s in self.domain.strategies}
        self.current[self._strategy_of(initial_type)] = 1.0
        return dict(self.current)

    def step(self, belief: DetectorOutput, alarm: bool) -> dict[str, float]:
        if alarm:
            self.engaged = True
            if self.config.mode == "switch":
                best = self.domain.partner_types[int(np.argmax(belief.type_probs))]
                self.current = {s: 0.0 for s in self.domain.strategies}
                self.current[self._strategy_of(best)] = 1.0
        if self.engaged and self.config.mode == "blend":
            target = self._weights_of(np.asarray(belief.type_probs))
            a = self.config.smoothing
            self.current = {s: a * self.current[s] + (1 - a) * target[s] for s in target}
        return dict(self.current)
