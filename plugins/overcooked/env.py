"""Overcooked (Carroll et al. 2019) as a regime domain, on the real overcooked-ai 1.1.0 game.

The ego (player 0) is a scripted cook whose strategy the adapter picks; the partner
(player 1) follows the episode's Schedule of types. Every schedule starts with the shared
cooperative warm-up, labelled "cooperative", which lasts t_div ~ U[30, 50] steps (paper Sec.
"Overcooked cross-domain evaluation"). Protocols (the paper's "-1"/"-2" variants are
undefined there; docs/fidelity.md (overcooked)):

- v1: warm-up, then the partner diverges into its type; the scored change is t_div.
- v2: warm-up, divergence into a first type, then a mid-episode switch to a second type at
  t_s ~ U[switch_window] (at least `min_gap` steps after t_div); the scored change is t_s.

Record t holds o_t = both players' 96-D `featurize_state_mdp` features (ego's first), a^c_{t-1}
as an index into Action.INDEX_TO_ACTION, and signals of the step that led to o_t: "reward"
(sparse soup reward), "soups" (deliveries), "ego_soups", "partner_soups", "distance"
(Manhattan distance between the two cooks at t). Record 0 reports zeros.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from regime import (
    ActionChange,
    DomainInfo,
    Environment,
    PartnerPolicy,
    PluginConfig,
    Schedule,
    StepRecord,
    derive_seed,
)
from regime.plugins.overcooked import compat
from regime.plugins.overcooked.compat import Action, Direction
from regime.plugins.overcooked.cook import KitchenView, Mover, guard, server, solo
from regime.plugins.overcooked.partners import WarmUp

WARMUP = WarmUp.name  # label of the shared warm-up segment
EGO, PARTNER = 0, 1
# ego strategies: task functions of cook.py
STRATEGIES = {"team": server, "solo": solo, "guard": guard}
STRATEGY_OF_TYPE = {
    WARMUP: "team",  # a cooperative partner cooks: the ego plates and serves
    "reliable": "team",  # the partner feeds the pots: divide the labour
    "lazy": "solo",  # nobody else cooks: do the whole recipe
    "saboteur": "guard",  # soups get stolen: race for them and recover dumped ones
    "erratic": "solo",  # the partner cannot be counted on
}
# Every episode starts with the shared cooperative warm-up, whatever the types that follow,
# so the ego starts as it would with a cooperative partner (team) and No-Detect keeps it.
INITIAL_STRATEGY = "team"


class OvercookedConfig(PluginConfig):
    # the paper's three layouts; 1.1.0's `counter_circuit` is a different multi-order layout
    layout: Literal["cramped_room", "asymmetric_advantages", "counter_circuit_o_1order"] = (
        "cramped_room"
    )
    # paper Sec. "Overcooked cross-domain evaluation": t_div ~ U[30, 50]
    divergence_window: tuple[int, int] = (30, 50)
    min_gap: int = Field(default=20, ge=1)  # v2: steps of the first type before the switch
    strategy_choice: Literal["argmax", "sample"] = "argmax"
    control_dt: float = Field(default=0.2, gt=0)  # seconds per step; the paper gives none
    # seeded start cells and orientations (each cook stays in the region of its standard
    # start: Asymmetric Advantages has two); off: the layout's fixed start every episode
    random_start: bool = True

    @model_validator(mode="after")
    def _window(self) -> OvercookedConfig:
        lo, hi = self.divergence_window
        if not 1 <= lo <= hi:
            raise ValueError(f"divergence_window: expected 1 <= start <= end; got {[lo, hi]}")
        return self


class Overcooked(Environment):
    name = "overcooked"
    Config = OvercookedConfig
    protocols = ("v1", "v2")
    # one sampled key says little: compare the key frequencies of the last 3 steps and the 3
    # before (total variation)
    action_change = ActionChange(window=3)

    def __init__(self, config: PluginConfig | None, partners: Mapping[str, PartnerPolicy]):
        super().__init__(config, partners)
        self.info = self.describe(self.config, tuple(self.partners))
        self.warmups = {name: WarmUp(policy) for name, policy in self.partners.items()}
        self.kitchen = compat.load_layout(self.config.layout)
        self.game = compat.make_env(self.kitchen, horizon=10**9)

    @classmethod
    def describe(cls, config: OvercookedConfig, partners: Sequence[str]) -> DomainInfo:
        types = (WARMUP, *(p for p in partners if p != WARMUP))
        return DomainInfo(
            name="overcooked",
            obs_dim=192,
            action_kind="discrete",
            action_dim=len(Action.ALL_ACTIONS),
            partner_types=types,
            strategies=tuple(STRATEGIES),
            # a third party's partner type gets the safe default: cook alone
            strategy_of_type={t: STRATEGY_OF_TYPE.get(t, "solo") for t in types},
            control_dt=config.control_dt,
            initial_strategy=INITIAL_STRATEGY,
        )

    @classmethod
    def raw_steps_per_s(cls, config: PluginConfig, steps: int = 200) -> float:
        """The bare game producing its observation: `OvercookedEnv.step` with seeded random
        joint actions and overcooked-ai's own state features (`featurize_state`, the
        observation every step records), without the scripted cooks."""
        import time

        kitchen = compat.load_layout(config.layout)
        game = compat.make_env(kitchen, horizon=10**9)
        rng = np.random.default_rng(0)
        actions = Action.ALL_ACTIONS
        joint = [(actions[int(a)], actions[int(b)]) for a, b in rng.integers(len(actions),
                                                                              size=(steps, 2))]
        game.reset(regen_mdp=False)
        start = time.process_time()  # CPU time: other processes' load does not move it
        for pair in joint:
            game.step(pair)
            kitchen.mdp.featurize_state(game.state, kitchen.mlam)
        return steps / (time.process_time() - start)

    # ------------------------------------------------------------------ schedules

    @classmethod
    def check_schedule(
        cls, config: OvercookedConfig, horizon: int, switch_window: tuple[int, int],
        protocol: str,
    ) -> list[tuple[tuple[str, ...], str]]:
        """The divergence (v1) and the switch after it (v2) happen inside the horizon."""
        problems = super().check_schedule(config, horizon, switch_window, protocol)
        hi = config.divergence_window[1]
        if hi >= horizon:
            problems.append((("options", "divergence_window"), "expected the divergence "
                             f"before the horizon ({horizon}); "
                             f"got {list(config.divergence_window)}"))
        elif protocol == "v2" and max(switch_window[1], hi + config.min_gap) >= horizon:
            problems.append((("options", "min_gap"), "v2 switches at least min_gap steps "
                             f"after the divergence: divergence_window end {hi} + min_gap "
                             f"{config.min_gap} must stay below the horizon ({horizon})"))
        return problems

    def schedule(
        self,
        rng: np.random.Generator,
        index: int,
        horizon: int,
        switch_window: tuple[int, int],
        transitions: Sequence[tuple[str, str]],
        protocol: str,
    ) -> Schedule:
        """v1 cycles the types by episode index; v2 cycles the transitions."""
        lo, hi = self.config.divergence_window
        t_div = int(rng.integers(lo, hi + 1))
        if protocol == "v1":
            types = list(dict.fromkeys(after for _, after in transitions))
            return Schedule(((WARMUP, 0), (types[index % len(types)], t_div)), scored=1)
        if protocol != "v2":
            raise ValueError(f"unknown protocol {protocol!r}; expected one of {self.protocols}")
        before, after = transitions[index % len(transitions)]
        start = max(switch_window[0], t_div + self.config.min_gap)
        end = max(switch_window[1], start)
        if end >= horizon:
            raise ValueError(
                f"v2 needs t_div + min_gap < horizon; got t_div {t_div}, min_gap "
                f"{self.config.min_gap}, switch_window {list(switch_window)}, horizon {horizon}"
            )
        t_s = int(rng.integers(start, end + 1))
        return Schedule(((WARMUP, 0), (before, t_div), (after, t_s)), scored=2)

    # ------------------------------------------------------------------ episodes

    def reset(self, seed: int, schedule: Schedule, horizon: int) -> StepRecord:
        self.schedule_ = schedule
        self.t = 0
        self.game.reset(regen_mdp=False)
        if self.config.random_start:
            self._place_cooks(np.random.default_rng(derive_seed(seed, "overcooked", "start")))
        partner_rng = np.random.default_rng(derive_seed(seed, "overcooked", "partner"))
        for policy in self.partners.values():
            policy.reset(partner_rng)  # one stream: identical warm-ups across types
        self.ego_rng = np.random.default_rng(derive_seed(seed, "overcooked", "ego"))
        self.ego = Mover(self.kitchen, EGO, self.ego_rng)
        zeros = {"reward": 0.0, "soups": 0.0, "ego_soups": 0.0, "partner_soups": 0.0}
        return self._record(None, zeros)

    def _place_cooks(self, rng: np.random.Generator) -> None:
        """Distinct random cells, each reachable from that cook's standard start."""
        mp, taken = self.kitchen.mp, []
        cells = self.kitchen.mdp.get_valid_player_positions()
        for player in self.game.state.players:
            home = player.pos_and_or
            options = [
                c for c in cells
                if c not in taken and mp.positions_are_connected(home, (c, home[1]))
            ]
            cell = options[int(rng.integers(len(options)))]
            player.update_pos_and_or(cell, Direction.ALL_DIRECTIONS[int(rng.integers(4))])
            taken.append(cell)

    def _strategy(self, weights: Mapping[str, float]) -> str:
        names = self.info.strategies
        w = np.array([max(float(weights.get(s, 0.0)), 0.0) for s in names])
        if self.config.strategy_choice == "sample" and w.sum() > 0:
            return names[int(self.ego_rng.choice(len(names), p=w / w.sum()))]
        return names[int(np.argmax(w))]  # ties: the first in info.strategies

    def _partner_policy(self, t: int) -> tuple[PartnerPolicy, bool]:
        """The acting policy at t; during the warm-up, the warm-up of the type that comes next."""
        segments = self.schedule_.segments
        current = self.schedule_.type_at(t)
        if current != WARMUP:
            return self.partners[current], False
        following = next((n for n, start in segments if start > t and n != WARMUP), None)
        if following is None:
            raise ValueError(f"schedule {segments}: the warm-up must be followed by a type")
        return self.warmups[following], True

    def step(self, strategy: Mapping[str, float]) -> StepRecord:
        state = self.game.state
        task = STRATEGIES[self._strategy(strategy)]
        ego_action = self.ego.act(state, task(self.kitchen, state, EGO))
        policy, warmup = self._partner_policy(self.t)
        view = KitchenView(state, self.kitchen, PARTNER, self.t, warmup)
        partner_action = self.partner_act(policy, view)
        joint = [None, None]
        joint[EGO], joint[PARTNER] = ego_action, partner_action
        _, reward, _, info = self.game.step(tuple(joint))
        self.t += 1
        delivered = [float(r > 0) for r in info["sparse_r_by_agent"]]  # soups that score
        signals = {
            "reward": float(reward),
            "soups": sum(delivered),
            "ego_soups": delivered[EGO],
            "partner_soups": delivered[PARTNER],
        }
        return self._record(Action.ACTION_TO_INDEX[partner_action], signals)

    def _record(self, partner_action: int | None, signals: dict[str, float]) -> StepRecord:
        state = self.game.state
        features = self.kitchen.mdp.featurize_state(state, self.kitchen.mlam)
        obs = np.concatenate([features[EGO], features[PARTNER]]).astype(np.float32)
        (ex, ey), (px, py) = (p.position for p in state.players)
        signals = {**signals, "distance": float(abs(ex - px) + abs(ey - py))}
        return StepRecord(self.t, obs, partner_action, self.schedule_.type_at(self.t), signals)
