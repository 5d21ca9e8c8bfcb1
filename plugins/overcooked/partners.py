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

from dataclasses import replace

from pydantic import Field

from regime import ActionDistribution, PartnerPolicy, PluginConfig
from regime.plugins.overcooked.cook import (
    KitchenView,
    Mover,
    Pick,
    either,
    feeder,
    full_recipe,
    random_key,
    random_motion,
    thief,
)


class Cook(PartnerPolicy):
    """Shared warm-up and movement; subclasses define `diverged`, this step's Pick once the
    warm-up is over. `decide` draws nothing; `draw` takes the Pick's action with the seeded
    draw the cooks have always made (cook.Pick), so the episodes are the same either way."""

    domain = "overcooked"

    def reset(self, rng) -> None:
        super().reset(rng)
        self.mover: Mover | None = None

    def decide(self, view: KitchenView) -> Pick:
        if self.mover is None:
            self.mover = Mover(view.kitchen, view.index, self.rng)
        if view.warmup:
            goals = full_recipe(view.kitchen, view.state, view.index)
            return self._phase(self.mover.plan(view.state, goals), "warmup")
        return self.diverged(view)

    def draw(self, dist: ActionDistribution):
        assert isinstance(dist, Pick), "an Overcooked cook draws only its own Picks"
        return self.mover.take(dist, self.rng)

    @staticmethod
    def _phase(pick: Pick, phase: str) -> Pick:
        return replace(pick, phase=phase)

    def diverged(self, view: KitchenView) -> Pick:
        raise NotImplementedError


class Reliable(Cook):
    name = "reliable"

    def diverged(self, view: KitchenView) -> Pick:
        goals = feeder(view.kitchen, view.state, view.index)
        return self._phase(self.mover.plan(view.state, goals), "feed" if goals else "wait")


class LazyConfig(PluginConfig):
    idle_prob: float = Field(default=0.9, ge=0.0, le=1.0)  # chance of standing still a step


class Lazy(Cook):
    name = "lazy"
    Config = LazyConfig

    def diverged(self, view: KitchenView) -> Pick:
        idle = random_motion(self.config.idle_prob)
        return self._phase(self.mover.plan(view.state, [], override=idle), "idle")


class SaboteurConfig(PluginConfig):
    loiter_stay_prob: float = Field(default=0.5, ge=0.0, le=1.0)  # between thefts


class Saboteur(Cook):
    name = "saboteur"
    Config = SaboteurConfig

    def diverged(self, view: KitchenView) -> Pick:
        goals = thief(view.kitchen, view.state, view.index)
        if goals:
            return self._phase(self.mover.plan(view.state, goals), "steal")
        loiter = random_motion(self.config.loiter_stay_prob)
        return self._phase(self.mover.plan(view.state, [], override=loiter), "loiter")


class ErraticConfig(PluginConfig):
    noise: float = Field(default=0.5, ge=0.0, le=1.0)  # chance of a random key per step


class Erratic(Cook):
    name = "erratic"
    Config = ErraticConfig

    def diverged(self, view: KitchenView) -> Pick:
        # a coin picks a random key or the cook's own move (which may toss a tie-break coin)
        cook = self.mover.plan(view.state, full_recipe(view.kitchen, view.state, view.index))
        pick = either(self.config.noise, random_key(), cook)
        return self._phase(self.mover.plan(view.state, [], override=pick), "cook")


class WarmUp(PartnerPolicy):
    """The shared warm-up as a policy of its own: the type that follows it, told that the
    warm-up is on. The domain acts through one per type during the warm-up, so that at t_div
    the acting policy changes as at any switch, and `regime bench observability` can continue
    the warm-up as the shadow of the type that diverges."""

    name = "cooperative"
    domain = "overcooked"

    def __init__(self, following: Cook) -> None:
        super().__init__()
        self.following = following

    def decide(self, view: KitchenView) -> Pick:
        return self.following.decide(replace(view, warmup=True))

    def draw(self, dist: ActionDistribution):
        return self.following.draw(dist)
