"""The ManiSkill shared-workspace domain (paper Sec. "Experimental Setup") as an Environment.

Both agents are scripted on the real ManiSkill3 simulator (`SharedWorkspace-v1`, CPU PhysX,
pd_ee_delta_pos at 20 Hz). The ego (arm 0) blends pick-and-place strategies by the adapter's
weights; the partner (arm 1) follows the schedule's current type. Every random draw comes from
the episode seed: cube, goals and each segment's partner style.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from regime import (
    ActionChange,
    DomainInfo,
    Environment,
    PartnerPolicy,
    PluginConfig,
    Schedule,
    StepRecord,
)

from .ego import STRATEGIES, EgoConfig, EgoController
from .layout import OBS_DIM, SLICES
from .view import PartnerView

AREA_X = (-0.3, 0.3)  # the shared 0.6 m x 0.4 m area (paper Sec. "Experimental Setup")
AREA_Y = (-0.2, 0.2)
BASE_YAW = (np.pi / 2, -np.pi / 2)  # ego faces +y, partner faces -y (see scene.py)
# The strategy that suits each partner type: race beside a helper (it gets out of the way) or a
# passive partner (it stays back), let a competitor take its turn, keep clearance from a
# blocker (docs/fidelity.md (maniskill)).
STRATEGY_OF_TYPE = {
    "helper": "race",
    "passive": "race",
    "competitor": "yield",
    "blocker": "detour",
}
# Every episode starts with the nominal program, whatever the partner (no type's strategy: the
# ego knows nothing of its partner before an alarm); No-Detect keeps it all episode.
INITIAL_STRATEGY = "proceed"


class SharedWorkspaceConfig(PluginConfig):
    # PhysX keeps hidden state across a plain reset: the same seed replayed after another
    # episode drifts by 1e-6 at the first grasp and by centimetres later. Rebuilding the scene
    # each reset (~0.5 s) makes an episode depend on its seed alone, whatever ran before it.
    fresh_scene: bool = True
    ego: EgoConfig = EgoConfig()
    collision_distance: float = Field(default=0.10, gt=0)  # paper Sec. "Metrics": < 0.1 m
    close_distance: float = Field(default=0.15, gt=0)  # paper: < 0.15 m (1.5x collision)
    cube_x: tuple[float, float] = (-0.15, 0.15)  # cube spawn, middle of the shared area
    cube_y: tuple[float, float] = (-0.02, 0.10)
    goal_x: tuple[float, float] = (0.12, 0.22)  # |x| of the two goal regions on the ego's side
    goal_y: tuple[float, float] = (-0.16, -0.08)
    # rest points behind each side of the area: the partner's home, the ego's standoff
    home_y: float = 0.32
    home_z: float = 0.30


def _base_frame(yaw: float) -> np.ndarray:
    """3x3 rotation taking a world-frame delta into a base frame of the given yaw."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


class SharedWorkspace(Environment):
    """Two Panda arms, one cube; obs = the paper's 48-D vector (layout.OBS_LAYOUT)."""

    name = "maniskill"
    Config = SharedWorkspaceConfig
    # 2: type-independent initial strategy, partner-agnostic proceed, contact reflex (issue 9)
    code_version: ClassVar[int] = 2
    action_change = ActionChange(components=(0, 1, 2))  # dx, dy, dz: the gripper is not motion

    def __init__(
        self, config: SharedWorkspaceConfig | None, partners: Mapping[str, PartnerPolicy]
    ) -> None:
        super().__init__(config, partners)
        self.info = self.describe(self.config, tuple(self.partners))
        self._sim: Any = None
        self._to_base = [_base_frame(y) for y in BASE_YAW]

    @classmethod
    def describe(cls, config: SharedWorkspaceConfig, partners: Sequence[str]) -> DomainInfo:
        missing = set(partners) - set(STRATEGY_OF_TYPE)
        if missing:
            raise ValueError(f"no ego strategy for partner types {sorted(missing)}")
        return DomainInfo(
            name="maniskill",
            obs_dim=OBS_DIM,
            action_kind="continuous",
            action_dim=4,  # partner's world-frame [dx, dy, dz, gripper]
            partner_types=tuple(partners),
            strategies=STRATEGIES,
            strategy_of_type={k: STRATEGY_OF_TYPE[k] for k in partners},
            control_dt=0.05,  # 20 Hz (paper Sec. "Metrics": 50 ms control loop)
            initial_strategy=INITIAL_STRATEGY,
        )

    # ------------------------------------------------------------------ simulator
    def _make(self) -> Any:
        import gymnasium as gym

        from . import scene

        env = gym.make(
            scene.ENV_ID,
            obs_mode="none",
            reward_mode="none",
            control_mode="pd_ee_delta_pos",
            sim_backend="cpu",  # the readers below assume CPU tensors
            render_backend="none",
        )
        sim = env.unwrapped
        assert sim.control_freq * self.info.control_dt == 1.0, "one step must be 50 ms"
        self._uids = list(sim.agent.agents_dict)
        return sim

    def _read(self) -> np.ndarray:
        """The 48-D observation from the simulator's own poses and joint positions."""
        import torch

        raw = torch.cat(
            [
                self._ego_agent.tcp.pose.raw_pose,
                self._partner_agent.tcp.pose.raw_pose,
                self._ego_agent.robot.get_qpos(),
                self._partner_agent.robot.get_qpos(),
                self._sim.cube.pose.raw_pose,
            ],
            dim=1,
        )[0].numpy()
        obs = np.empty(OBS_DIM)
        obs[:39] = raw
        ego, partner, cube = obs[0:3], obs[7:10], obs[32:35]
        obs[SLICES["cube_from_ego"]] = cube - ego
        obs[SLICES["cube_from_partner"]] = cube - partner
        gap = partner - ego
        obs[45] = np.sqrt(gap @ gap)
        flat = np.hypot(gap[0], gap[1])
        obs[SLICES["direction_xy"]] = gap[:2] / flat if flat > 1e-9 else 0.0
        return obs

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int, schedule: Schedule, horizon: int) -> StepRecord:
        if self._sim is None:
            self._sim = self._make()
        c = self.config
        rng = np.random.default_rng(seed)
        cube_xy = (rng.uniform(*c.cube_x), rng.uniform(*c.cube_y))
        side = rng.choice([-1.0, 1.0])
        goals = [
            np.array([side * k * rng.uniform(*c.goal_x), rng.uniform(*c.goal_y)])
            for k in (1.0, -1.0)
        ]
        self._sim.reset(
            seed=int(seed),
            options={
                "cube_xy": cube_xy,
                "cube_yaw": float(rng.uniform(-0.3, 0.3)),
                "reconfigure": c.fresh_scene,
            },
        )
        self._ego_agent, self._partner_agent = self._sim.agent.agents  # new at each rebuild
        self.seed, self._schedule, self.horizon = seed, schedule, horizon
        self.t = 0
        self._segment = -1
        self._partner_home = np.array([0.0, c.home_y, c.home_z])
        self._obs = self._read()
        self.ego = EgoController(c.ego, goals, np.array([0.0, -c.home_y, c.home_z]))
        return self._record(None)

    def _segment_at(self, t: int) -> int:
        return max(i for i, (_, start) in enumerate(self._schedule.segments) if start <= t)

    def _partner(self) -> PartnerPolicy:
        """The policy acting at step t; reset with its own seeded rng when its segment begins."""
        segment = self._segment_at(self.t)
        ptype = self._schedule.segments[segment][0]
        policy = self.partners[ptype]
        if segment != self._segment:
            self._segment = segment
            policy.reset(np.random.default_rng([self.seed, segment, 1]))
        return policy

    def step(self, strategy: Mapping[str, float]) -> StepRecord:
        obs = self._obs
        ego_tcp, partner_tcp, cube = obs[0:3], obs[7:10], obs[32:35]
        partner_fingers = obs[30] + obs[31]
        ego_action = self.ego.act(strategy, ego_tcp, obs[21] + obs[22], cube, partner_tcp)
        view = PartnerView(
            t=self.t,
            partner_tcp=partner_tcp.copy(),
            ego_tcp=ego_tcp.copy(),
            cube=cube.copy(),
            ego_target=self.ego.target.copy(),
            ego_holding=self.ego.holding,
            partner_holding=bool(
                np.linalg.norm(cube - partner_tcp) < 0.03 and 0.02 < partner_fingers < 0.06
            ),
            partner_home=self._partner_home,
            area_x=AREA_X,
            area_y=AREA_Y,
        )
        partner_action = np.asarray(self.partner_act(self._partner(), view), dtype=float)
        self._sim.step(
            {
                self._uids[0]: self._command(0, ego_action),
                self._uids[1]: self._command(1, partner_action),
            }
        )
        self.t += 1
        self._obs = self._read()
        return self._record(partner_action)

    def _command(self, arm: int, action: np.ndarray) -> np.ndarray:
        """World-frame [dx, dy, dz, g] -> the arm's base frame (pd_ee_delta_pos convention)."""
        out = np.empty(4, dtype=np.float32)
        out[:3] = self._to_base[arm] @ action[:3]
        out[3] = action[3]
        return out

    def _record(self, partner_action: np.ndarray | None) -> StepRecord:
        d = float(self._obs[45])
        ego = self.ego
        # how far the partner stands from the ego's straight path to its current target
        start, end, partner = self._obs[0:3], ego.target, self._obs[7:10]
        span = end - start
        u = float(np.clip((partner - start) @ span / max(span @ span, 1e-12), 0.0, 1.0))
        path_distance = float(np.linalg.norm(start + u * span - partner))
        return StepRecord(
            t=self.t,
            obs=self._obs.copy(),
            partner_action=partner_action,
            partner_type=self._schedule.type_at(self.t),
            signals={
                "ee_distance": d,
                "collision": float(d < self.config.collision_distance),
                "close_range": float(d < self.config.close_distance),
                "switch": float(self.t in self._schedule.change_times),
                "ego_progress": ego.progress,
                "placements": float(ego.placements),
                "success": float(ego.placements > 0),
                "ego_holding": float(ego.holding),
                "partner_path_distance": path_distance,
            },
        )

    def close(self) -> None:
        if self._sim is not None:
            self._sim.close()
            self._sim = None

    @classmethod
    def raw_steps_per_s(cls, config: PluginConfig, steps: int = 200) -> float:
        """Raw TwoRobotPickCube-v1 stepping in the same control mode (bench.py)."""
        from .bench import raw_steps_per_s

        return raw_steps_per_s(steps)

    @classmethod
    def bench(cls, steps: int = 400) -> dict[str, float]:
        """Steps/s of the full episode loop vs raw TwoRobotPickCube-v1 (see bench.py)."""
        from .bench import run

        return run(steps)
