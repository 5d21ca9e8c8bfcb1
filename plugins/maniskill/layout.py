"""The paper's 48-D observation (Sec. "Experimental Setup"), one named slice per part.

All positions are in the world frame (origin at the table-top centre, z up, metres);
quaternions are wxyz. The ego is arm 0 (base at y = -0.5), the partner arm 1 (y = +0.5).
Tests check each slice against the simulator's own poses and joint positions.
"""

from __future__ import annotations

OBS_LAYOUT: tuple[tuple[str, int, int, str], ...] = (
    # name, start, stop, meaning
    ("ego_tcp_pose", 0, 7, "ego TCP pose: position xyz + quaternion wxyz, world frame"),
    ("partner_tcp_pose", 7, 14, "partner TCP pose: position xyz + quaternion wxyz, world frame"),
    ("ego_qpos", 14, 23, "ego joint positions: 7 arm joints (rad) + 2 finger joints (m)"),
    ("partner_qpos", 23, 32, "partner joint positions: 7 arm joints (rad) + 2 fingers (m)"),
    ("cube_pose", 32, 39, "cube pose: position xyz + quaternion wxyz, world frame"),
    ("cube_from_ego", 39, 42, "cube position minus ego TCP position, world frame"),
    ("cube_from_partner", 42, 45, "cube position minus partner TCP position, world frame"),
    ("ee_distance", 45, 46, "distance between the two TCPs (m); collision < 0.10, close < 0.15"),
    ("direction_xy", 46, 48, "unit vector from ego TCP to partner TCP in the table plane (xy)"),
)
OBS_DIM = 48
SLICES: dict[str, slice] = {name: slice(a, b) for name, a, b, _ in OBS_LAYOUT}
