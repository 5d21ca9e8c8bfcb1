"""The adapter that never adapts: open-loop evaluation inside a closed-loop matrix.

The ego keeps the domain's initial strategy whatever the detector says, so every detector of a
seed faces exactly the episodes No-Detect plays (the paper's open-loop switch F1, ablation
table), and alarms are scored without changing what they are scored on.
"""

from __future__ import annotations

from regime import Adapter, DetectorOutput


class FixedAdapter(Adapter):
    name = "fixed"
    adapts = False  # tables call what it is scored on open loop

    def reset(self) -> dict[str, float]:
        self.initial = self.domain.initial_weights()
        return dict(self.initial)

    def step(self, belief: DetectorOutput, alarm: bool) -> dict[str, float]:
        return dict(self.initial)
