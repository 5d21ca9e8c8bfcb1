"""Episode sets as model tensors, and the batches one epoch draws from them.

Switch labels: s_t = 1 for t in [c + 1, c + k] after each change c of the schedule
(k = `switch_width`; `switch_label="scored"`: only c = t_s): a^c_c is the first action of
the new type and reaches a detector at c + 1 (core/interfaces.py).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from torch import Tensor, nn

from regime.core.dataset import EpisodeSet
from regime.core.episode import visible_step
from regime.core.training.model import DomainIO


def switch_labels(change_times: np.ndarray, horizon: int, width: int) -> np.ndarray:
    """s_t = 1 for t in [c + 1, c + width] after each change c (rows of (N,) or (N, C), -1
    padded): the first steps at which the change is visible to a detector."""
    changes = np.asarray(change_times).reshape(len(change_times), -1)
    t = np.arange(horizon)[None, :, None]
    c = changes[:, None, :]
    hit = (c >= 0) & (t >= c + 1) & (t <= c + width)
    return hit.any(-1).astype(np.float32)


def visible_types(types: np.ndarray, delay: int | None) -> np.ndarray:
    """(N, H) type indices as a privileged detector's Truth carries them (`visible_step`):
    the type of step t - delay, or the initial type everywhere when delay is None."""
    steps = [visible_step(t, delay) for t in range(types.shape[1])]
    return np.ascontiguousarray(types[:, steps])


@dataclass
class SequenceData:
    """An EpisodeSet as model tensors: z from the frozen backbone, encoded a^c_{t-1}, targets."""

    z: Tensor  # (N, H, d_z)
    prev: Tensor  # (N, H, A+1) float or (N, H) long
    actions: Tensor  # (N, H, A) float or (N, H) long
    types: Tensor  # (N, H) long
    switch: Tensor  # (N, H) float
    context: Tensor  # (N, H) long: the types a privileged model is given (visible_types)

    def __len__(self) -> int:
        return self.z.shape[0]

    @property
    def horizon(self) -> int:
        return self.z.shape[1]

    def take(self, index: Tensor, start: Tensor | None = None, length: int | None = None) -> dict:
        """Rows `index`, optionally the windows [start, start + length) of each."""
        keys = ("z", "prev", "actions", "types", "switch", "context")
        out = {k: getattr(self, k)[index] for k in keys}
        if start is None:
            return out
        offsets = start[:, None] + torch.arange(length)[None, :]
        rows = torch.arange(len(index))[:, None]
        return {k: v[rows, offsets] for k, v in out.items()}


@torch.inference_mode()
def encode_backbone(module: nn.Module, obs: np.ndarray, chunk: int = 4096) -> Tensor:
    flat = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32)).reshape(-1, obs.shape[-1])
    z = torch.cat([module(flat[i : i + chunk]) for i in range(0, len(flat), chunk)])
    return z.reshape(*obs.shape[:-1], -1).clone()


def model_inputs(
    backbone: nn.Module, io: DomainIO, obs: np.ndarray, prev: np.ndarray
) -> tuple[Tensor, Tensor]:
    """Whole episodes (N, H, ...) from t = 0 as a model reads them: backbone features and
    a^c_{t-1} encoded by `io` (`prev[:, 0]` is unused: no partner action yet)."""
    first = np.zeros(obs.shape[:2], dtype=bool)
    first[:, 0] = True
    return encode_backbone(backbone, obs), io.encode_prev(prev, first)


def sequence_data(
    data: EpisodeSet, backbone: nn.Module, io: DomainIO, switch_width: int,
    label: Literal["changes", "scored"] = "changes", truth_delay: int | None = 0,
) -> SequenceData:
    """Model tensors for an episode set; switch labels after every change of the schedule
    (e.g. Overcooked's divergence and its switch) or only after the scored one; the context
    a privileged model reads is what its Truth would carry (`truth_delay`)."""
    changes = data.change_times if label == "changes" else data.switch_times
    z, prev = model_inputs(backbone, io, data.obs, data.previous_actions())
    return SequenceData(
        z=z,
        prev=prev,
        actions=torch.from_numpy(data.actions),
        types=torch.from_numpy(data.types),
        switch=torch.from_numpy(switch_labels(changes, data.horizon, switch_width)),
        context=torch.from_numpy(visible_types(data.types, truth_delay)),
    )


def batches(
    data: SequenceData, batch_size: int, generator: torch.Generator, window: int | None
) -> Iterator[dict]:
    """One epoch: whole episodes, or (window set) N * ceil(H / window) random windows."""
    n = len(data)
    if window is None or window >= data.horizon:
        order = torch.randperm(n, generator=generator)
        for i in range(0, n, batch_size):
            yield data.take(order[i : i + batch_size])
        return
    count = n * math.ceil(data.horizon / window)
    rows = torch.randint(n, (count,), generator=generator)
    starts = torch.randint(data.horizon - window + 1, (count,), generator=generator)
    for i in range(0, count, batch_size):
        yield data.take(rows[i : i + batch_size], starts[i : i + batch_size], window)
