"""The `SharedWorkspace-v1` ManiSkill scene: two facing Panda arms and one cube.

Importing this module imports ManiSkill (~3 s) and registers the env with ManiSkill's and
gymnasium's registries. World frame: origin at the table-top centre, z up. The shared area is
x in [-0.3, 0.3], y in [-0.2, 0.2] (0.6 m x 0.4 m, domain.AREA_X/AREA_Y); the ego
arm's base is at y = -0.5 facing +y, the partner's at y = +0.5 facing -y (ENVIRONMENT.md's
verified layout: both TCPs reach every corner of the area at z = 0.03).
"""

from __future__ import annotations

import gc

import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.utils.building import actors
from mani_skill.utils.registration import register_env
from mani_skill.utils.scene_builder.table import TableSceneBuilder
from mani_skill.utils.structs.pose import Pose
from transforms3d.euler import euler2quat

from . import fastpath

fastpath.install()  # bit-identical, ~20% off a control step (fastpath.py)

ENV_ID = "SharedWorkspace-v1"
BASE_Y = 0.5
# ego base at -y facing +y (yaw +pi/2); partner mirrored
BASE_YAW = (np.pi / 2, -np.pi / 2)
# a ready pose that keeps the two TCPs apart (the Panda rest keyframe makes them collide)
READY_QPOS = np.array([0.0, -0.5, 0.0, -2.6, 0.0, 2.1, np.pi / 4, 0.04, 0.04])
CUBE_HALF = 0.02
GC_EVERY = 20


@register_env(ENV_ID, max_episode_steps=10_000)
class SharedWorkspaceScene(BaseEnv):
    """Scene only: no task reward (reward_mode "none"), no observation (the domain assembles
    the paper's 48-D vector itself; the goal regions live in the ego controller). The cube's
    placement comes from `options` so that all randomness is the domain's seeded Generator.

    reset options: {"cube_xy": (x, y), "cube_yaw": float}.
    """

    SUPPORTED_ROBOTS = [("panda", "panda")]
    SUPPORTED_REWARD_MODES = ("none",)

    def __init__(self, *args, robot_uids=("panda", "panda"), **kwargs):
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    def _load_agent(self, options: dict):
        poses = [
            sapien.Pose(p=[0, sign * BASE_Y, 0], q=euler2quat(0, 0, yaw))
            for sign, yaw in zip((-1, 1), BASE_YAW, strict=True)
        ]
        super()._load_agent(options, poses)

    def _load_scene(self, options: dict):
        self.table_scene = TableSceneBuilder(env=self)
        self.table_scene.build()
        self.cube = actors.build_cube(
            self.scene,
            half_size=CUBE_HALF,
            color=[1, 0, 0, 1],
            name="cube",
            initial_pose=sapien.Pose(p=[0, 0, CUBE_HALF]),
        )

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        self._place_arms()
        cx, cy = options.get("cube_xy", (0.0, 0.0))
        yaw = float(options.get("cube_yaw", 0.0))
        q = torch.tensor(np.array([euler2quat(0, 0, yaw)]), dtype=torch.float32)
        p = torch.tensor([[cx, cy, CUBE_HALF]], dtype=torch.float32)
        self.cube.set_pose(Pose.create_from_pq(p, q))
        self.cube.set_linear_velocity(torch.zeros((1, 3)))
        self.cube.set_angular_velocity(torch.zeros((1, 3)))

    def _place_arms(self) -> None:
        # MultiAgent.reset(init_qpos) indexes its dict wrongly (ENVIRONMENT.md): reset each arm
        for agent, sign, yaw in zip(self.agent.agents, (-1, 1), BASE_YAW, strict=True):
            agent.reset(torch.as_tensor(READY_QPOS[None], dtype=torch.float32))
            agent.robot.set_pose(sapien.Pose(p=[0, sign * BASE_Y, 0], q=euler2quat(0, 0, yaw)))

    def _clear(self):
        # BaseEnv._clear runs a full gc.collect() on every rebuild (to release GPU memory):
        # 60% of a CPU rebuild. Collecting every GC_EVERY rebuilds keeps memory flat (a
        # dropped scene leaves ~0.4 MB of cycles) at a twentieth of the cost.
        self._close_viewer()
        self.agent = None
        self._sensors = dict()
        self._human_render_cameras = dict()
        self.scene = None
        self._hidden_objects = []
        self._rebuilds = getattr(self, "_rebuilds", 0) + 1
        if self._rebuilds % GC_EVERY == 0:
            gc.collect()

    def evaluate(self):
        return {}

    def _get_obs_extra(self, info: dict):
        return {}
