"""Map partner types to ego strategies, revising on alarms, hard or blended.

mode "switch": each alarm opens a re-decision window in which the ego follows the most
probable type's strategy step by step, for at least `redecide_steps` steps and then until the
belief is confident (max p >= `confidence`); it then holds that strategy until the next alarm.
An alarm that fires before the type belief has caught up (it still names the old type) is
thus corrected by the later belief instead of locking the ego on the old strategy.
`redecide_steps: 0, confidence: 0` is the alarm-instant rule (adopt the argmax, hold).
mode "blend": after the first alarm the strategy weights follow the type distribution,
smoothed by an EMA (`smoothing`), which revises the ego's behaviour gradually (paper Sec.
"Adaptation quality": smooth belief revision). Both start from the domain's type-independent
initial strategy (Adapter.reset).
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from regime import Adapter, DetectorOutput, DomainInfo, PluginConfig


class BeliefConfig(PluginConfig):
    mode: Literal["switch", "blend"] = "switch"
    smoothing: float = Field(default=0.0, ge=0.0, lt=1.0)  # EMA weight on the old strategy
    # switch mode: 20 steps = 1 s at ManiSkill's 20 Hz (docs/fidelity.md, Core)
    redecide_steps: int = Field(default=20, ge=0)
    confidence: float = Field(default=0.9, ge=0.0, le=1.0)
    strategy_of_type: dict[str, str] | None = None  # override the domain's default mapping


class BeliefAdapter(Adapter):
    name = "belief"
    Config = BeliefConfig
    code_version: ClassVar[int] = 2  # 2: type-independent start, re-decision window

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

    def reset(self) -> dict[str, float]:
        self.engaged = False
        self.following: int | None = None  # steps since the alarm that opened the window
        self.current = self.domain.initial_weights()
        return dict(self.current)

    def step(self, belief: DetectorOutput, alarm: bool) -> dict[str, float]:
        probs = np.asarray(belief.type_probs, dtype=float)
        if alarm:
            self.engaged = True
            self.following = 0
        if self.config.mode == "switch" and self.following is not None:
            best = int(np.argmax(probs))
            self.current = dict.fromkeys(self.domain.strategies, 0.0)
            self.current[self._strategy_of(self.domain.partner_types[best])] = 1.0
            done = self.following >= self.config.redecide_steps
            if done and probs[best] >= self.config.confidence:
                self.following = None
            else:
                self.following += 1
        if self.engaged and self.config.mode == "blend":
            target = self._weights_of(probs)
            a = self.config.smoothing
            self.current = {s: a * self.current[s] + (1 - a) * target[s] for s in target}
        return dict(self.current)
