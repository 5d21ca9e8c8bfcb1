"""The four partner types (paper Sec. "Experimental Setup"), scripted on world-frame views.

Each draws its own style at reset (speed, offsets, noise) from the rng the domain passes, and
adds per-step action noise, so one frame does not reveal the type. A policy starts from
whatever state the previous segment left (the domain resets it at its segment's start), so a
mid-episode switch is a change of commands, never of the simulator state.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from regime import ActionDistribution, PartnerPolicy

from .view import CLOSED, OPEN, PartnerView, to_action, toward


class _Scripted(PartnerPolicy):
    domain = "maniskill"
    code_version: ClassVar[int] = 2  # 2: intruding competitor and blocker (issue 9)
    noise = 0.05  # per-step action noise (action units; 0.05 = 5 mm of commanded motion)

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.speed = float(rng.uniform(0.035, 0.06))
        self.offset = rng.normal(0.0, 0.02, size=3)

    def _action(self, move: np.ndarray, gripper: float, phase: str) -> ActionDistribution:
        sd = np.array([self.noise, self.noise, self.noise, 0.0])
        return ActionDistribution(mean=to_action(move, gripper), sd=sd, clip=(-1.0, 1.0),
                                  phase=phase)

    def _home(self, view: PartnerView) -> np.ndarray:
        return view.partner_home + self.offset


class _Fetcher(_Scripted):
    """Shared stage machine of Helper and Competitor: go to the cube, grasp, carry it to a
    drop point, release, go home and rest; `_drop` and `_wants_cube` differ by type."""

    rest_range = (10, 30)  # steps spent at home after a retreat

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.stage = "approach"
        self.counter = 0
        self.rest = 0

    def _drop(self, view: PartnerView) -> np.ndarray:
        raise NotImplementedError

    def _wants_cube(self, view: PartnerView) -> bool:
        raise NotImplementedError

    def _go(self, stage: str) -> None:
        self.stage, self.counter = stage, 0

    def _fetch(self, view: PartnerView, speed: float) -> tuple[np.ndarray, float]:
        tcp, cube = view.partner_tcp, view.cube
        flat = float(np.linalg.norm(tcp[:2] - cube[:2]))
        self.counter += 1
        if self.stage == "approach":
            if flat < 0.015 and abs(tcp[2] - cube[2] - 0.07) < 0.03:
                self._go("descend")
            return toward(tcp, cube + [0, 0, 0.07], speed), OPEN
        if self.stage == "descend":
            if flat > 0.03:
                self._go("approach")
            elif tcp[2] - cube[2] < 0.01 or self.counter > 20:
                self._go("grasp")
            return toward(tcp, cube, speed), OPEN
        if self.stage == "grasp":
            if self.counter >= 5:
                self._go("carry")
            return np.zeros(3), CLOSED
        if self.stage == "carry":
            if not view.partner_holding:
                self._retreat()
                return np.zeros(3), OPEN
            drop = self._drop(view)
            if float(np.linalg.norm(tcp - drop)) < 0.02 or self.counter > 60:
                self._go("release")
            return toward(tcp, drop, speed), CLOSED
        # release: open, then go home (retreat)
        if self.counter >= 3:
            self._retreat()
        return np.zeros(3), OPEN

    def _retreat(self) -> None:
        self._go("home")
        self.rest = int(self.rng.integers(*self.rest_range))

    def _speed(self, view: PartnerView) -> float:
        return self.speed

    def decide(self, view: PartnerView) -> ActionDistribution:
        go_home = toward(view.partner_tcp, self._home(view), self.speed)
        if self.stage == "home":
            self.rest -= 1
            if self.rest > 0 or not self._wants_cube(view):
                return self._action(go_home, OPEN, "home")
            self._go("approach")
        elif self.stage in ("approach", "descend") and not self._wants_cube(view):
            self._retreat()
            return self._action(go_home, OPEN, "home")
        move, gripper = self._fetch(view, self._speed(view))
        return self._action(move, gripper, self.stage)


class Helper(_Fetcher):
    """Yields the workspace and moves the object toward the ego: fetches the cube only while
    the ego is far from it, hands it over on the ego's side, and keeps away otherwise."""

    name = "helper"
    keep_away = 0.25

    def _wants_cube(self, view: PartnerView) -> bool:
        ego_far = float(np.linalg.norm(view.ego_tcp - view.cube)) > self.keep_away
        partner_clear = float(np.linalg.norm(view.ego_tcp - view.partner_tcp)) > self.keep_away
        return (
            not view.ego_holding and ego_far and partner_clear and view.cube[1] > -0.02
        )

    def _drop(self, view: PartnerView) -> np.ndarray:
        return np.array([view.cube[0], -0.06 + self.offset[1], 0.05])

    def decide(self, view: PartnerView) -> ActionDistribution:
        # yield: when the ego comes close, get out of its way (dropping the cube if carrying)
        near = float(np.linalg.norm(view.ego_tcp - view.partner_tcp)) < self.keep_away
        if near:
            if self.stage != "home":
                self._retreat()
            away = view.partner_tcp + [0.0, 0.1, 0.05]
            return self._action(toward(view.partner_tcp, away, self.speed), OPEN, "yield")
        return super().decide(view)


class Competitor(_Fetcher):
    """Races the ego to grasp the cube wherever it lies, into the ego's grasp region: carries
    it to its own side and retreats on success; while the ego holds the cube it lunges at it
    (to within `lunge_distance` of the cube, at the ego's fingers), gives up and rests."""

    name = "competitor"
    rest_range = (10, 30)
    lunge_distance = 0.08

    def _wants_cube(self, view: PartnerView) -> bool:
        return True

    def _drop(self, view: PartnerView) -> np.ndarray:
        return np.array([view.cube[0] * 0.5, 0.06 + self.offset[1], 0.05])

    def _speed(self, view: PartnerView) -> float:
        return self.speed * 1.6  # racing

    def decide(self, view: PartnerView) -> ActionDistribution:
        if view.ego_holding and self.stage in ("approach", "descend"):
            if float(np.linalg.norm(view.partner_tcp - view.cube)) < self.lunge_distance:
                self._retreat()
                return self._action(toward(view.partner_tcp, self._home(view), self.speed), OPEN,
                                    "home")
            return self._action(toward(view.partner_tcp, view.cube, self._speed(view)), OPEN,
                                "lunge")
        return super().decide(view)


class Blocker(_Scripted):
    """Interposes on the ego's path within contact distance of the ego's TCP, at its height,
    swaying across the path, in bouts: an ego that pushes on keeps running into it; one that
    keeps clearance waits out a bout and works while the blocker draws back."""

    name = "blocker"
    bout_range = (25, 50)  # steps spent interposing before a pause
    pause_range = (10, 25)  # steps spent drawing back toward home

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.reach = float(rng.uniform(0.06, 0.12))  # m ahead of the ego's TCP on its path
        self.speed = float(rng.uniform(0.04, 0.065))
        self.sway = float(rng.uniform(0.03, 0.07))  # amplitude (m) across the path
        self.period = float(rng.uniform(14, 30))  # steps
        self.phase = float(rng.uniform(0, 2 * np.pi))
        self.left = int(rng.integers(*self.bout_range))
        self.pausing = False

    def decide(self, view: PartnerView) -> ActionDistribution:
        self.left -= 1
        if self.left <= 0:
            self.pausing = not self.pausing
            self.left = int(self.rng.integers(*(self.pause_range if self.pausing
                                                 else self.bout_range)))
        if self.pausing:
            return self._action(toward(view.partner_tcp, self._home(view), self.speed), OPEN,
                                "pause")
        path = view.ego_target - view.ego_tcp
        length = float(np.linalg.norm(path))
        ahead = path / max(length, 1e-6) * min(self.reach, length)
        across = np.array([-path[1], path[0], 0.0])
        across /= max(float(np.linalg.norm(across)), 1e-6)
        wave = np.sin(2 * np.pi * view.t / self.period + self.phase)
        spot = view.ego_tcp + ahead + self.sway * wave * across
        spot[0] = np.clip(spot[0], *view.area_x)
        spot[1] = np.clip(spot[1], *view.area_y)
        spot[2] = np.clip(view.ego_tcp[2], 0.04, 0.25)
        return self._action(toward(view.partner_tcp, spot, self.speed), OPEN, "bout")


class Passive(_Scripted):
    """Minimal motion: withdraws to its rest point (after a switch it may be mid-table) and
    then stays there, drifting by a few millimetres."""

    name = "passive"
    noise = 0.03

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.speed = float(rng.uniform(0.02, 0.035))

    def decide(self, view: PartnerView) -> ActionDistribution:
        home = self._home(view)
        far = float(np.linalg.norm(view.partner_tcp - home)) > 0.05
        speed = self.speed if far else 0.002
        return self._action(toward(view.partner_tcp, home, speed), OPEN,
                            "withdraw" if far else "hold")
