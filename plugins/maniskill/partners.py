"""The four partner types (paper Sec. "Experimental Setup"), scripted on world-frame views.

Each type is a program of phases that head for type-specific places (docs/fidelity.md quotes
the paper's sentence beside each). Two rules keep steady state smooth and only a switch
abrupt (issue 18):

- within a segment the commanded motion changes by at most `rate` action units per step and
  component, so a type's phases blend into each other instead of jumping;
- a new segment's policy starts from its own command (the rate limit binds only from its
  second step), so a switch is as abrupt as the two programs differ, and every type keeps a
  place of its own (all within the arm's reach), so two types at rest differ as well.

Each type is stereotyped: one speed and one shape per type, so that the paper's few hundred
training episodes cover its steady state; only where it rests and the phase of its idle motion
are drawn at each segment's start (from the rng the domain passes), and per-step Gaussian
noise is added to its motion. A policy starts from whatever state the previous segment left
(the domain resets it at its segment's start), so a mid-episode switch is a change of
commands, never of the simulator state.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from regime import ActionDistribution, PartnerPolicy

from .view import CLOSED, OPEN, PartnerView, to_action, toward


class _Scripted(PartnerPolicy):
    domain = "maniskill"
    code_version: ClassVar[int] = 3  # 3: rate-limited commands, places of their own (issue 18)
    noise = 0.03  # per-step action noise sd (action units; 0.03 = 3 mm of commanded motion)
    rate = 0.1  # the most a command changes per step and component within a segment
    speed = 0.0425  # m per step
    # where every type rests, drawn per segment from one region on the partner's side (in
    # reach), so that a resting arm's position does not tell its type
    rest_region = (np.array([-0.24, 0.08, 0.12]), np.array([0.24, 0.18, 0.26]))

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.place = rng.uniform(*self.rest_region)  # this segment's resting place
        self.command: np.ndarray | None = None  # the last motion command (action units)

    def _action(self, move: np.ndarray, gripper: float, phase: str) -> ActionDistribution:
        """The distribution of this step's action for a wanted displacement `move` (m)."""
        mean = to_action(move, gripper)
        if self.command is not None:
            mean[:3] = self.command + np.clip(mean[:3] - self.command, -self.rate, self.rate)
        self.command = mean[:3].copy()
        sd = np.array([self.noise, self.noise, self.noise, 0.0])
        return ActionDistribution(mean=mean, sd=sd, clip=(-1.0, 1.0), phase=phase)

    def _to(self, view: PartnerView, place: np.ndarray, speed: float | None = None,
            gripper: float = OPEN, phase: str = "") -> ActionDistribution:
        return self._action(toward(view.partner_tcp, place, speed or self.speed), gripper,
                            phase)


def _away_from_ego_x(view: PartnerView) -> float:
    """The side of the table (sign of x) the ego is not on."""
    return -1.0 if view.ego_tcp[0] > 0 else 1.0


class _Fetcher(_Scripted):
    """Shared grasp machine of Helper and Competitor: approach the cube at `approach` (from the
    cube), descend onto it, grasp, carry it to a drop point, release; the approach and `_drop`
    differ by type."""

    approach = np.array([0.0, 0.0, 0.07])  # from above

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.stage = "wait"
        self.counter = 0

    def _drop(self, view: PartnerView) -> np.ndarray:
        raise NotImplementedError

    def _go(self, stage: str) -> None:
        self.stage, self.counter = stage, 0

    def _fetch(self, view: PartnerView, speed: float) -> ActionDistribution:
        tcp, cube = view.partner_tcp, view.cube
        self.counter += 1
        if self.stage == "approach":
            if float(np.linalg.norm(tcp - cube - self.approach)) < 0.02:
                self._go("descend")
            return self._to(view, cube + self.approach, speed, OPEN, "approach")
        if self.stage == "descend":
            if float(np.linalg.norm(tcp - cube)) > float(np.linalg.norm(self.approach)) + 0.03:
                self._go("approach")
            elif float(np.linalg.norm(tcp - cube)) < 0.012 or self.counter > 20:
                self._go("grasp")
            return self._to(view, cube, speed, OPEN, "descend")
        if self.stage == "grasp":
            if self.counter >= 5:
                self._go("carry")
            return self._action(np.zeros(3), CLOSED, "grasp")
        if self.stage == "carry":
            if not view.partner_holding:
                self._go("wait")
                return self._action(np.zeros(3), OPEN, "carry")
            drop = self._drop(view)
            if float(np.linalg.norm(tcp - drop)) < 0.02 or self.counter > 60:
                self._go("release")
            return self._to(view, drop, speed, CLOSED, "carry")
        # release: open, then leave
        if self.counter >= 3:
            self._go("wait")
        return self._action(np.zeros(3), OPEN, "release")


class Helper(_Fetcher):
    """Yields the workspace and moves the object toward the ego: fetches the cube only while
    the ego is far from it and hands it over on the ego's side; otherwise stands by high up on
    the side of the table the ego is not on (crossing over as the ego moves), and backs away
    upward whenever the ego comes close."""

    name = "helper"
    keep_away = 0.22
    orbit = 0.03  # m: radius of its standby circle
    orbit_period = 12.0  # steps

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.orbit_phase = float(rng.uniform(0, 2 * np.pi))

    def _wants_cube(self, view: PartnerView) -> bool:
        ego_far = float(np.linalg.norm(view.ego_tcp - view.cube)) > self.keep_away
        return not view.ego_holding and ego_far and view.cube[1] > -0.02

    def _drop(self, view: PartnerView) -> np.ndarray:
        return np.array([view.cube[0], -0.06, 0.05])

    def decide(self, view: PartnerView) -> ActionDistribution:
        near = float(np.linalg.norm(view.ego_tcp - view.partner_tcp)) < self.keep_away
        if near and self.stage in ("wait", "approach", "descend"):
            self._go("wait")
            away = view.partner_tcp + [0.0, 0.1, 0.1]
            return self._to(view, away, phase="yield")
        if self.stage == "wait" and self._wants_cube(view):
            self._go("approach")
        elif self.stage in ("approach", "descend") and not self._wants_cube(view):
            self._go("wait")
        if self.stage != "wait":
            return self._fetch(view, self.speed)
        # stand by on the side the ego is not on, sliding across as the ego moves, and
        # circle there at a steady speed (its idle signature: a passive holds still, and a
        # circle, unlike a bob, never comes to rest)
        place = self.place.copy()
        place[0] = -abs(place[0]) * np.tanh(view.ego_tcp[0] / 0.08)
        angle = 2 * np.pi * view.t / self.orbit_period + self.orbit_phase
        place[:2] += self.orbit * np.array([np.cos(angle), np.sin(angle)])
        return self._to(view, place, phase="standby")


class Competitor(_Fetcher):
    """Races the ego to grasp the cube wherever it lies, into the ego's grasp region: stalks
    low behind the cube, darts in to grab it whenever the ego does not hold it, carries it to
    its own side and retreats on success; while the ego holds the cube it lunges at it again and
    again (to within `lunge_distance`, then back to stalking distance)."""

    name = "competitor"
    race = 0.085  # m per step while racing for the cube or lunging at it
    lunge_distance = 0.08
    retreat_range = (8, 20)  # steps spent at its own rest after a success
    behind = np.array([0.0, 0.12, 0.06])  # the stalking place, from the cube

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.retreat = 0
        self.lunged = False

    def _drop(self, view: PartnerView) -> np.ndarray:
        return np.array([view.cube[0] * 0.5, 0.1, 0.05])

    def decide(self, view: PartnerView) -> ActionDistribution:
        if self.stage in ("grasp", "carry", "release"):
            done = self.stage == "release" and self.counter >= 2
            dist = self._fetch(view, self.race)
            if done:
                self.retreat = int(self.rng.integers(*self.retreat_range))
            return dist
        if self.retreat > 0:
            self.retreat -= 1
            stalk = view.cube + self.behind  # back to stalking the cube
            return self._to(view, stalk, phase="retreat")
        to_cube = float(np.linalg.norm(view.partner_tcp - view.cube))
        if view.ego_holding:
            self._go("wait")
            stalk = view.cube + self.behind
            if to_cube < self.lunge_distance:
                self.lunged = True
            elif float(np.linalg.norm(view.partner_tcp - stalk)) < 0.03:
                self.lunged = False  # backed off: lunge again
            if not self.lunged:
                return self._to(view, view.cube, self.race, phase="lunge")
            return self._to(view, stalk, phase="stalk")
        self.lunged = False
        if self.stage == "wait":
            self._go("approach")
        return self._fetch(view, self.race)


class Blocker(_Scripted):
    """Interposes between the ego and its target within contact distance of the ego's TCP, at
    its height, swaying across the path without pause: an ego that pushes on keeps running
    into it."""

    name = "blocker"
    speed = 0.055
    reach = 0.09  # m ahead of the ego's TCP on its path
    sway = 0.07  # amplitude (m) across the path
    period = 22.0  # steps

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        self.phase = float(rng.uniform(0, 2 * np.pi))

    def decide(self, view: PartnerView) -> ActionDistribution:
        wave = np.sin(2 * np.pi * view.t / self.period + self.phase)
        path = view.ego_target - view.ego_tcp
        length = float(np.linalg.norm(path))
        ahead = path / max(length, 1e-6) * min(self.reach, length)
        across = np.array([-path[1], path[0], 0.0])
        across /= max(float(np.linalg.norm(across)), 1e-6)
        spot = view.ego_tcp + ahead + self.sway * wave * across
        spot[0] = np.clip(spot[0], *view.area_x)
        spot[1] = np.clip(spot[1], *view.area_y)
        spot[2] = np.clip(view.ego_tcp[2], 0.04, 0.25)
        return self._to(view, spot, phase="interpose")


class Passive(_Scripted):
    """Minimal motion: holds still wherever the switch finds it, without creeping."""

    name = "passive"

    def decide(self, view: PartnerView) -> ActionDistribution:
        return self._action(np.zeros(3), OPEN, "hold")
