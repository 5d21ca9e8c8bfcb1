"""A faster, bit-identical quaternion product for ManiSkill's batch-1 CPU poses.

ManiSkill's `pd_ee_delta_pos` controller composes and inverts poses in torch at every control
step (`Pose.__mul__`, `Pose.inv`, via `quaternion_raw_multiply`): ~26 products per step, each
some 30 tensor operations on 1 x 4 tensors, about a fifth of a step's time. For a single
float32 CPU quaternion pair without gradients, `quaternion_raw_multiply` here computes the
same expressions in the same order on float32 numpy scalars, so every product rounds exactly
as torch's does (tests compare them bit for bit, and whole episodes); anything else goes to
ManiSkill's own function.
"""

from __future__ import annotations

import numpy as np
import torch

_original = None


def _fast_raw_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    if (a.shape == (1, 4) and b.shape == (1, 4) and a.dtype == b.dtype == torch.float32
            and a.device.type == b.device.type == "cpu"
            and not (a.requires_grad or b.requires_grad)):
        aw, ax, ay, az = a.numpy()[0]
        bw, bx, by, bz = b.numpy()[0]
        return torch.from_numpy(np.array([[
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]], dtype=np.float32))
    return _original(a, b)


def install() -> None:
    """Route ManiSkill's quaternion products through the fast path (idempotent)."""
    global _original
    from mani_skill.utils.geometry import rotation_conversions

    if _original is None:
        _original = rotation_conversions.quaternion_raw_multiply
    rotation_conversions.quaternion_raw_multiply = _fast_raw_multiply


def uninstall() -> None:
    """ManiSkill's own function again (tests compare the two)."""
    from mani_skill.utils.geometry import rotation_conversions

    if _original is not None:
        rotation_conversions.quaternion_raw_multiply = _original
