"""Oracle (privileged: ground-truth switch time) and No-Detect (never alarms)."""

from __future__ import annotations

import numpy as np
from pydantic import Field

from regime import Detector, DetectorOutput, EpisodeContext, PluginConfig, Truth


class OracleConfig(PluginConfig):
    # The switch's first effect is visible one step after t_s (a^c_{t_s} arrives at t_s + 1),
    # which gives the paper's Oracle latency of 1.0 (Table "Closed-loop performance").
    delay: int = Field(default=1, ge=0)


class Oracle(Detector):
    """Alarms exactly `delay` steps after each true change and reports the true type then:
    its Truth at t is the type of step t - delay, so it knows a change once it is visible."""

    name = "oracle"
    Config = OracleConfig
    privileged = True
    calibrated = False
    role = "oracle"

    def __init__(self, config, domain) -> None:
        super().__init__(config, domain)
        self.truth_delay = self.config.delay

    def reset(self, context: EpisodeContext) -> None:
        self.types = context.domain.partner_types
        self.visible: str | None = None

    def step(self, obs, partner_action, truth: Truth | None = None) -> DetectorOutput:
        if truth is None:
            raise RuntimeError("Oracle is privileged: it needs the runner's Truth")
        changed = self.visible is not None and truth.partner_type != self.visible
        self.visible = truth.partner_type
        probs = np.zeros(len(self.types))
        probs[self.types.index(self.visible)] = 1.0
        return DetectorOutput(switch_prob=float(changed), type_probs=probs)


class NoDetect(Detector):
    """Never alarms: the ego keeps the strategy it started with."""

    name = "no-detect"
    calibrated = False
    role = "no-detection"

    def reset(self, context: EpisodeContext) -> None:
        k = len(context.domain.partner_types)
        self.uniform = np.full(k, 1.0 / k)

    def step(self, obs, partner_action, truth: Truth | None = None) -> DetectorOutput:
        return DetectorOutput(switch_prob=0.0, type_probs=self.uniform)
