"""The ego: a scripted pick-and-place controller whose motion blends strategies by weight.

One stage machine (reach, descend, grasp, lift, carry, lower, release, retract) decides where
the ego is heading and what the gripper does; each strategy turns that target into a motion
command, and the ego executes the weighted sum, so an adapter may blend strategies
continuously. The ego shuttles the cube between two goal regions on its side of the table, so
its task (and its exposure to the partner) lasts the whole episode. The strategies differ in
risk: `proceed` (the initial strategy, partner-agnostic at nominal speed) and `race` (faster)
run into a partner that intrudes; `yield` and `detour` give way, at a cost in progress. Under
every strategy a contact reflex backs the arm off a partner TCP closer than `reflex_distance`,
so a partner that keeps intruding is met again and again (one collision entry per contact).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from pydantic import Field

from regime import PluginConfig

from .view import CLOSED, OPEN, holding, to_action, toward

STRATEGIES = ("proceed", "race", "yield", "detour")
STAGES = ("reach", "descend", "grasp", "lift", "carry", "lower", "release", "retract")
HOVER = 0.08  # approach height above the cube (m)
CARRY_Z = 0.12
GOAL_RADIUS = 0.05  # a placement counts when the cube rests within this of the goal centre


class EgoConfig(PluginConfig):
    """Commanded speeds are per 50 ms step (the PD controller achieves ~40% of a command)."""

    proceed_speed: float = Field(default=0.05, gt=0)
    race_speed: float = Field(default=0.09, gt=0)
    yield_radius: float = Field(default=0.15, gt=0)  # partner this close to ego/target: back off
    yield_speed: float = Field(default=0.05, gt=0)
    clearance: float = Field(default=0.18, gt=0)  # detour keeps at least this from the partner
    detour_speed: float = Field(default=0.045, gt=0)
    # contact reflex of every strategy (the arm's low-level safety layer): a partner TCP this
    # close makes the ego back away for `reflex_steps` steps, then the strategy resumes
    reflex_distance: float = Field(default=0.095, gt=0)
    reflex_steps: int = Field(default=4, ge=0)
    reflex_speed: float = Field(default=0.06, gt=0)


class EgoController:
    """Stateful per episode; `act` returns the ego's world-frame [dx, dy, dz, g] action."""

    def __init__(self, config: EgoConfig, goals: list[np.ndarray], home: np.ndarray):
        self.config = config
        self.goals = goals  # alternating goal-region centres (x, y) on the ego's side
        self.home = home  # standoff point on the ego's side, where yield waits
        self.goal_index = 0
        self.stage = 0
        self.counter = 0
        self.placements = 0
        self.cycles = 0  # pick-and-place cycles finished, successful or not
        self.target = home.copy()
        self.holding = False
        self.recoil = 0  # steps of contact reflex left

    @property
    def goal(self) -> np.ndarray:
        return self.goals[self.goal_index % len(self.goals)]

    def _advance(self, tcp: np.ndarray, cube: np.ndarray, fingers: float) -> float:
        """Update the stage from the world state; return the gripper command."""
        self.holding = holding(tcp, cube, fingers)
        name = STAGES[self.stage]
        flat = float(np.linalg.norm(tcp[:2] - cube[:2]))
        goal = self.goal
        self.counter += 1
        if name == "reach":
            self.target = np.array([cube[0], cube[1], cube[2] + HOVER])
            if flat < 0.015 and abs(tcp[2] - self.target[2]) < 0.03:
                self._enter(1)
        elif name == "descend":
            self.target = cube.copy()
            if flat > 0.03:
                self._enter(0)
            elif tcp[2] - cube[2] < 0.01 or self.counter > 20:
                self._enter(2)
        elif name == "grasp":
            self.target = cube.copy()
            if self.counter >= 5:
                self._enter(3)
            return CLOSED
        elif name in ("lift", "carry", "lower"):
            if not self.holding:
                self._enter(0)
                return OPEN
            if name == "lift":
                self.target = np.array([cube[0], cube[1], CARRY_Z])
                if tcp[2] > CARRY_Z - 0.02:
                    self._enter(4)
            elif name == "carry":
                self.target = np.array([goal[0], goal[1], CARRY_Z])
                if float(np.linalg.norm(tcp[:2] - goal)) < 0.015:
                    self._enter(5)
            else:
                self.target = np.array([goal[0], goal[1], 0.025])
                if cube[2] < 0.03 or self.counter > 25:
                    self._enter(6)
            return CLOSED
        elif name == "release":
            if self.counter >= 4:
                if float(np.linalg.norm(cube[:2] - goal)) < GOAL_RADIUS and cube[2] < 0.03:
                    self.placements += 1
                self._enter(7)
        elif name == "retract":
            self.target = np.array([tcp[0], tcp[1], CARRY_Z + 0.03])
            if tcp[2] > CARRY_Z:
                self.goal_index += 1
                self.cycles += 1
                self._enter(0)
        return OPEN

    def _enter(self, stage: int) -> None:
        self.stage = stage
        self.counter = 0

    def _motion(self, name: str, tcp: np.ndarray, partner: np.ndarray) -> np.ndarray:
        c = self.config
        target = self.target
        if name == "proceed":  # the nominal program: straight on, whatever the partner does
            return toward(tcp, target, c.proceed_speed)
        if name == "race":
            return toward(tcp, target, c.race_speed, gain=2.0)
        dist = float(np.linalg.norm(tcp - partner))
        if name == "yield":
            near_target = float(np.linalg.norm(target - partner)) < c.yield_radius
            if not (near_target or dist < c.yield_radius * 0.8):
                return toward(tcp, target, c.yield_speed)
            return toward(tcp, self.home, c.yield_speed)  # wait at the standoff
        # detour: head for the target but give way inside the clearance, backing off toward
        # the standoff (behind the ego's side of the area) harder the closer the partner is
        move = toward(tcp, target, c.detour_speed)
        if dist < c.clearance:
            push = min(1.0, 2.0 * (c.clearance - dist) / c.clearance)
            move = (1 - push) * move + push * toward(tcp, self.home, 2 * c.detour_speed)
        return move

    def act(
        self,
        strategy: Mapping[str, float],
        tcp: np.ndarray,
        fingers: float,
        cube: np.ndarray,
        partner: np.ndarray,
    ) -> np.ndarray:
        gripper = self._advance(tcp, cube, fingers)
        c = self.config
        gap = tcp - partner
        dist = float(np.linalg.norm(gap))
        if dist < c.reflex_distance:
            self.recoil = c.reflex_steps
        if self.recoil > 0:
            self.recoil -= 1
            away = gap / max(dist, 1e-6) + np.array([0.0, 0.0, 0.5])
            return to_action(away / np.linalg.norm(away) * c.reflex_speed, gripper)
        move = np.zeros(3)
        for name, weight in strategy.items():
            if weight > 0:
                move += weight * self._motion(name, tcp, partner)
        return to_action(move, gripper)

    @property
    def progress(self) -> float:
        """Cycles finished plus the fraction of the current cycle's stages done (monotone
        except when a dropped cube sends the ego back to reaching)."""
        return self.cycles + self.stage / len(STAGES)
