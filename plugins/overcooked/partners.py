"""The four Overcooked partner types (paper Sec. "Overcooked cross-domain evaluation").

Every type plays the same cooperative warm-up (the package's greedy cook, seeded movement)
while `view.warmup` is on, drawing from the episode's partner Generator in the same order,
so under one seed all types act identically until t_div. After it each diverges:

- Reliable: a dependable teammate that keeps the pots filled and cooking, and leaves plating
  and delivery to the ego.
- Lazy: stands around; now and then shuffles a step; never picks anything up.
- Saboteur: grabs every soup as it finishes and dumps it on the counter farthest from the
  serving window; loiters in between.
- Erratic: a cook that half the time (`noise`) presses a random key instead.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from regime import PartnerPolicy, PluginConfig
from regime.plugins.overcooked.compat import sample_action
from regime.plugins.overcooked.cook import (
    KitchenView,
    Mover,
    feeder,
    full_recipe,
    random_motion,
    thief,
)


class Cook(PartnerPolicy):
    """Shared warm-up and movement; subclasses define `diverged`."""

    domain = "overcooked"

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.mover: Mover | None = None

    def act(self, view: KitchenView):
        if self.mover is None:
            self.mover = Mover(view.kitchen, view.index, self.rng)
        if view.warmup:
            return self.mover.act(view.state, full_recipe(view.kitchen, view.state, view.index))
        return self.diverged(view)

    def diverged(self, view: KitchenView):
        raise NotImplementedError


class Reliable(Cook):
    name = "reliable"

    def diverged(self, view: KitchenView):
        return self.mover.act(view.state, feeder(view.kitchen, view.state, view.index))


class LazyConfig(PluginConfig):
    idle_prob: float = Field(default=0.9, ge=0.0, le=1.0)  # chance of standing still a step


class Lazy(Cook):
    name = "lazy"
    Config = LazyConfig

    def diverged(self, view: KitchenView):
        action = random_motion(self.rng, self.config.idle_prob)
        return self.mover.act(view.state, [], override=action)


class SaboteurConfig(PluginConfig):
    loiter_stay_prob: float = Field(default=0.5, ge=0.0, le=1.0)  # between thefts


class Saboteur(Cook):
    name = "saboteur"
    Config = SaboteurConfig

    def diverged(self, view: KitchenView):
        goals = thief(view.kitchen, view.state, view.index)
        if goals:
            return self.mover.act(view.state, goals)
        action = random_motion(self.rng, self.config.loiter_stay_prob)
        return self.mover.act(view.state, [], override=action)


class ErraticConfig(PluginConfig):
    noise: float = Field(default=0.5, ge=0.0, le=1.0)  # chance of a random key per step


class Erratic(Cook):
    name = "erratic"
    Config = ErraticConfig

    def diverged(self, view: KitchenView):
        if self.rng.random() < self.config.noise:
            action = sample_action(np.full(6, 1 / 6), self.rng)
            return self.mover.act(view.state, [], override=action)
        return self.mover.act(view.state, full_recipe(view.kitchen, view.state, view.index))
