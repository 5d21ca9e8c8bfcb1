"""What the domain hands a partner policy each step (world frame, metres), and motion helpers.

Partner actions are world-frame [dx, dy, dz, gripper] in [-1, 1]: 1.0 = a 0.1 m target
displacement (pd_ee_delta_pos), gripper +1 open / -1 closed. The domain rotates them into the
partner's base frame; detectors see (and predict) the world-frame vector.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ACTION_SCALE = 0.1  # metres per unit of pd_ee_delta_pos action
OPEN, CLOSED = 1.0, -1.0


@dataclass(frozen=True)
class PartnerView:
    t: int
    partner_tcp: np.ndarray  # (3,)
    ego_tcp: np.ndarray  # (3,)
    cube: np.ndarray  # (3,) cube centre
    ego_target: np.ndarray  # (3,) where the ego is heading now (cube or goal region)
    ego_holding: bool
    partner_holding: bool
    partner_home: np.ndarray  # (3,) the partner's rest TCP position
    area_x: tuple[float, float]
    area_y: tuple[float, float]


def toward(position: np.ndarray, target: np.ndarray, speed: float, gain: float = 1.5) -> np.ndarray:
    """A commanded displacement (m) toward `target`, proportional near it, capped at `speed`."""
    delta = (np.asarray(target) - position) * gain
    norm = float(np.linalg.norm(delta))
    return delta if norm <= speed else delta * (speed / norm)


def to_action(displacement: np.ndarray, gripper: float) -> np.ndarray:
    """World-frame displacement (m) + gripper -> a clipped [dx, dy, dz, g] action."""
    out = np.empty(4)
    out[:3] = np.clip(np.asarray(displacement) / ACTION_SCALE, -1.0, 1.0)
    out[3] = gripper
    return out


def holding(tcp: np.ndarray, cube: np.ndarray, fingers: float) -> bool:
    """Kinematic grasp test (cheap, unlike contact-force queries): cube between closed-ish
    fingers. `fingers` is the sum of the two finger joint positions (0.08 = fully open)."""
    return bool(np.linalg.norm(cube - tcp) < 0.03 and 0.02 < fingers < 0.06)
