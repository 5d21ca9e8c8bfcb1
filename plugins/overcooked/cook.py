"""Kitchen tasks and seeded movement shared by the ego cook and the partner types.

A task maps (kitchen, state, player index) to motion goals: (position, orientation) pairs
that face a terrain feature or counter, from the package's MediumLevelActionManager. An
empty list means "nothing to do: wait". `Mover` takes the first action of the cheapest
precomputed plan to one of the goals, preferring plans whose path avoids the other player,
and walks round the other player when it stands in the way. When the other player blocked
its last move, or comes next to it while it waits, it steps aside or waits a step, at
random from a seeded Generator (GreedyHumanModel unsticks from the unseeded global
np.random).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from regime import ActionDistribution
from regime.plugins.overcooked.compat import (
    Action,
    Direction,
    Kitchen,
    greedy_goals,
    sample_action,
)


@dataclass(frozen=True)
class KitchenView:
    """What the domain hands a partner policy each step (PartnerPolicy.act's `view`).

    warmup: the shared cooperative warm-up is on (every type then behaves identically).
    """

    state: Any  # OvercookedState
    kitchen: Kitchen
    index: int  # the partner's player index
    t: int
    warmup: bool


def _valid(k: Kitchen, state, index: int, goals: list) -> list:
    start = state.players_pos_and_or[index]
    return [g for g in goals if k.mp.is_valid_motion_start_goal_pair(start, g)]


def held(state, index: int) -> str | None:
    player = state.players[index]
    return player.get_object().name if player.has_object() else None


def _pots(k: Kitchen, state) -> dict:
    return k.mdp.get_pot_states(state)


def _full_pots(pots: dict) -> defaultdict:
    """Only the pots holding a full recipe (start_cooking_actions also takes partial ones)."""
    return defaultdict(list, {"3_items": pots["3_items"]})


def full_recipe(k: Kitchen, state, index: int) -> list:
    """The package's greedy cook: onions, cooking, dish, soup, delivery, all by itself."""
    return greedy_goals(k.mlam, state, index)


def _drop(k: Kitchen, state, index: int) -> list:
    """Put the held object on any empty counter (the Mover picks the nearest)."""
    empty = k.mdp.get_empty_counter_locations(state)
    return _valid(k, state, index, k.mlam._get_ml_actions_for_positions(empty))


def _carry_on(k: Kitchen, state, index: int, obj: str, pots: dict) -> list:
    """Use the held object; drop it when it has no use now (a full hand blocks every task)."""
    if obj == "soup":
        goals = k.mlam.deliver_soup_actions()
    elif obj == "dish":
        goals = k.mlam.pickup_soup_with_dish_actions(pots, only_nearly_ready=True)
    else:
        goals = k.mlam.put_onion_in_pot_actions(pots)
    return _valid(k, state, index, goals) or _drop(k, state, index)


def _wait_at(k: Kitchen, state, index: int, goals: list) -> list:
    """Walk to one of `goals` and stand there (idle, out of the pots' way) without interacting."""
    goals = _valid(k, state, index, goals)
    return [] if state.players_pos_and_or[index] in goals else goals


def server(k: Kitchen, state, index: int) -> list:
    """Division of labour: plate and deliver, start full pots, leave the onions to the partner."""
    pots = _pots(k, state)
    obj = held(state, index)
    if obj is not None:
        return _carry_on(k, state, index, obj, pots)
    if pots["cooking"] or pots["ready"]:
        dishes = k.mlam.pickup_dish_actions(k.mdp.get_counter_objects_dict(state))
        return _valid(k, state, index, dishes)
    # nothing to start: wait where it is (making way, see Mover)
    return _valid(k, state, index, k.mlam.start_cooking_actions(_full_pots(pots)))


def feeder(k: Kitchen, state, index: int) -> list:
    """A dependable teammate: keeps the pots filled and cooking, leaves plating to the ego."""
    pots = _pots(k, state)
    obj = held(state, index)
    if obj is not None:
        return _carry_on(k, state, index, obj, pots)
    onions = k.mlam.pickup_onion_actions(k.mdp.get_counter_objects_dict(state))
    if pots["3_items"]:
        return _valid(k, state, index, k.mlam.start_cooking_actions(_full_pots(pots)))
    if k.mlam.put_onion_in_pot_actions(pots):  # a pot takes onions
        return _valid(k, state, index, onions)
    return _wait_at(k, state, index, onions)


def solo(k: Kitchen, state, index: int, recover: bool = False) -> list:
    """The whole recipe alone, whatever the partner holds: onions, cooking, a dish as soon as
    a pot cooks, the soup, delivery. `recover`: first fetch soups left on counters."""
    pots = _pots(k, state)
    obj = held(state, index)
    if obj is not None:
        return _carry_on(k, state, index, obj, pots)
    counters = k.mdp.get_counter_objects_dict(state)
    tasks = []
    if recover:
        tasks.append(k.mlam.pickup_counter_soup_actions(counters))
    if pots["cooking"] or pots["ready"]:
        tasks.append(k.mlam.pickup_dish_actions(counters))
    tasks.append(k.mlam.start_cooking_actions(_full_pots(pots)))
    if k.mlam.put_onion_in_pot_actions(pots):
        tasks.append(k.mlam.pickup_onion_actions(counters))
    for goals in tasks:
        goals = _valid(k, state, index, goals)
        if goals:
            return goals
    return []


def guard(k: Kitchen, state, index: int) -> list:
    """Against a thief: solo, and win back every soup left on a counter first."""
    return solo(k, state, index, recover=True)


def thief(k: Kitchen, state, index: int) -> list:
    """Sabotage: take each soup as it finishes and dump it (or any onion it carries) on the
    empty counter farthest from a serving window. Empty (loiter) when no soup is cooking."""
    am, pots = k.mlam, _pots(k, state)
    obj = held(state, index)
    if obj in ("soup", "onion"):
        serving = k.mdp.get_serving_locations()
        empty = k.mdp.get_empty_counter_locations(state)
        far = sorted(
            empty,
            key=lambda c: (-min(abs(c[0] - s[0]) + abs(c[1] - s[1]) for s in serving), c),
        )
        for counter in far:
            goals = _valid(k, state, index, am._get_ml_actions_for_positions([counter]))
            if goals:
                return goals
        return []
    if not (pots["cooking"] or pots["ready"]):
        return []
    if obj is None:
        goals = am.pickup_dish_actions(k.mdp.get_counter_objects_dict(state))
    else:  # a dish: go and wait for the soup
        goals = am.pickup_soup_with_dish_actions(pots, only_nearly_ready=True)
    return _valid(k, state, index, goals)


@dataclass(frozen=True)
class Pick(ActionDistribution):
    """A step's action distribution over Action.INDEX_TO_ACTION (`probs`) with the seeded
    draw that takes it: `sample(rng)` makes exactly the Generator calls the scripted cooks
    have always made, so acting through decide/draw plays the same episodes as before."""

    sample: Callable[[np.random.Generator], Any] | None = None
    at: Any = None  # the mover's (position, orientation) when it decided (its bookkeeping)
    other: Any = None  # the other player's position then


def _one_hot(action) -> np.ndarray:
    probs = np.zeros(len(Action.ALL_ACTIONS))
    probs[Action.ACTION_TO_INDEX[action]] = 1.0
    return probs


def certain(action) -> Pick:
    return Pick(probs=_one_hot(action), sample=lambda rng: action)


def uniform(actions: list) -> Pick:
    """One of `actions`, equally likely (one `integers` draw)."""
    probs = sum(_one_hot(a) for a in actions) / len(actions)
    return Pick(probs=probs, sample=lambda rng: actions[int(rng.integers(len(actions)))])


def either(chance: float, first: Pick, second: Pick) -> Pick:
    """`first` with `chance` (one `random` draw decides), else `second`."""
    def sample(rng: np.random.Generator):
        return first.sample(rng) if rng.random() < chance else second.sample(rng)

    return Pick(probs=chance * first.probs + (1 - chance) * second.probs, sample=sample)


def random_motion(stay_prob: float) -> Pick:
    """STAY with `stay_prob`, else one of the four moves: aimless, never interacting."""
    return either(stay_prob, certain(Action.STAY), uniform(list(Direction.ALL_DIRECTIONS)))


def random_key() -> Pick:
    """Any of the six keys, as ``Action.sample`` with uniform probabilities would press it."""
    probs = np.full(len(Action.ALL_ACTIONS), 1 / len(Action.ALL_ACTIONS))
    return Pick(probs=probs, sample=lambda rng: sample_action(probs, rng))


AVOID_PENALTY = 8  # extra cost of a plan through the other player's cell


class Mover:
    """Walks cheapest plans to motion goals; unsticks with seeded side steps."""

    def __init__(self, kitchen: Kitchen, index: int, rng: np.random.Generator) -> None:
        self.kitchen = kitchen
        self.index = index
        self.rng = rng
        self.last: tuple[Any, Any] | None = None  # (pos_and_or before, action taken)
        self.other_last: Any = None  # the other player's position at the last step

    def act(self, state, goals: list):
        """The next action toward the cheapest goal (STAY without goals)."""
        return self.take(self.plan(state, goals), self.rng)

    def plan(self, state, goals: list, override: Pick | None = None) -> Pick:
        """The distribution of the next action toward the cheapest goal (STAY without goals),
        drawing nothing; `override`: an action chosen elsewhere, only recorded when taken."""
        me = state.players_pos_and_or[self.index]
        other = state.players[1 - self.index].position
        if override is not None:
            pick = override
        elif self._blocked(me):
            pick = self._side_step(state)
        elif not goals:  # waiting: make way if the other player is right there
            near = abs(me[0][0] - other[0]) + abs(me[0][1] - other[1]) == 1
            pick = self._side_step(state) if near else certain(Action.STAY)
        else:
            pick = self._toward(me, other, goals)
        return replace(pick, at=me, other=other)

    def take(self, pick: Pick, rng: np.random.Generator):
        """Draw `pick`'s action and remember it (a blocked move is noticed next step)."""
        action = pick.sample(rng)
        self.last = (pick.at, action)
        self.other_last = pick.other
        return action

    def _toward(self, me, other, goals: list) -> Pick:
        plans = [self.kitchen.mp.get_plan(me, g) for g in goals]
        through = [any(p == other for p, _ in path) for _, path, _ in plans]
        costs = [c + AVOID_PENALTY * t for (_, _, c), t in zip(plans, through, strict=True)]
        cheapest = np.flatnonzero(np.asarray(costs) == min(costs))

        def first_move(best: int):
            action = plans[best][0][0]
            if through[best] and other == self.other_last:
                # every plan runs into the other player, who stands still: go round it
                action = self._detour(me[0], other, goals) or action
            return action

        if len(cheapest) == 1:
            return certain(first_move(int(cheapest[0])))
        # equal-cost goals (two onion dispensers, two pots): a seeded coin decides
        moves = {int(b): first_move(int(b)) for b in cheapest}
        probs = sum(_one_hot(a) for a in moves.values()) / len(moves)
        return Pick(probs=probs, sample=lambda rng: moves[int(rng.choice(cheapest))])

    def _detour(self, start, other, goals):
        """First move of the shortest walk to a goal position around the other player's cell
        (the precomputed plans know one shortest route per goal, which it may block)."""
        targets = {pos for pos, _ in goals}
        free = set(self.kitchen.mdp.get_valid_player_positions()) - {other}
        first = {start: None}
        frontier = [start]
        while frontier:
            nxt = []
            for pos in frontier:
                if pos in targets and pos != start:
                    return first[pos]
                for d in Direction.ALL_DIRECTIONS:
                    step = Action.move_in_direction(pos, d)
                    if step in free and step not in first:
                        first[step] = first[pos] or d
                        nxt.append(step)
            frontier = nxt
        return None

    def _blocked(self, me) -> bool:
        return (
            self.last is not None
            and self.last[1] in Direction.ALL_DIRECTIONS
            and self.last[0] == me
        )

    def _side_step(self, state):
        pos, orientation = state.players_pos_and_or[self.index]
        other = state.players[1 - self.index].position
        moves = [Action.STAY]  # waiting a step breaks symmetric dances in corridors
        for d in Direction.ALL_DIRECTIONS:
            new_pos, _ = self.kitchen.mdp._move_if_direction(pos, orientation, d)
            if new_pos not in (pos, other):
                moves.append(d)
        return uniform(moves)
