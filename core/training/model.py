"""The model protocol every learned detector's head implements, and its per-domain parts.

A `SequenceModel` is an `nn.Module` with
    forward(z (B,T,d_z), prev (B,T,A+1) float | (B,T) long, types (B,T) long | None) -> HeadOutput
    init_state() -> state
    step(state, z_t (1,d_z), prev_t (1,A+1) | (1,), context_t (1,) | None) -> (HeadOutput, state)
HeadOutput fields are (B,T,...) from forward and (1,...) from step. `types` (labels) reach
forward only in training (model.training is True); a model must not read them in eval mode
(tests check). A model whose `privileged` is True also gets `context=` (B,T) long in forward
and context_t in step: the partner type its detector's Truth carries at each step
(`visible_types`, the rule `truth_at` applies live), never the per-step label. `prev` is
a^c_{t-1}, encoded by `DomainIO.encode_prev`: discrete actions as a long index with
`action_dim` meaning "no action yet" (t = 0); continuous ones as the vector plus a trailing
"no action yet" flag.

`DomainIO` holds the per-domain parts (action embedding, action decoder, type head) in
ModuleDicts keyed by domain name, so one trained core runs on another domain (cross-domain
cells): see docs/fidelity.md (detectors).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from regime.core.interfaces import DomainInfo
from regime.core.training.scan import linear_scan


@dataclass
class HeadOutput:
    """What a SequenceModel returns: raw action (vector or logits), type and switch logits."""

    action: Tensor
    type_logits: Tensor
    switch_logits: Tensor
    embedding: Tensor | None = None
    extra_loss: dict[str, Tensor] = field(default_factory=dict)
    internals: dict[str, Tensor] = field(default_factory=dict)


class DomainIO(nn.Module):
    """Per-domain input/output parts around a domain-agnostic core.

    act_in: a^c_{t-1} -> R^{d_act}; act_out: R^{d_action_in} -> action vector / logits;
    type_out: R^{d_type_in} -> K type logits. One entry per domain name.
    """

    def __init__(self, domain: DomainInfo, d_act: int, d_action_in: int, d_type_in: int):
        super().__init__()
        self.d_act, self.d_action_in, self.d_type_in = d_act, d_action_in, d_type_in
        self.act_in = nn.ModuleDict()
        self.act_out = nn.ModuleDict()
        self.type_out = nn.ModuleDict()
        self.domains: dict[str, DomainInfo] = {}
        self.add(domain)
        self.active = domain.name

    def _parts(self, domain: DomainInfo) -> tuple[nn.Module, nn.Module, nn.Module]:
        if domain.action_kind == "discrete":
            act_in: nn.Module = nn.Embedding(domain.action_dim + 1, self.d_act)
        else:
            act_in = nn.Linear(domain.action_dim + 1, self.d_act)
        return (
            act_in,
            nn.Linear(self.d_action_in, domain.action_dim),
            nn.Linear(self.d_type_in, len(domain.partner_types)),
        )

    def add(self, domain: DomainInfo, like: str | None = None) -> None:
        """Parts for a domain; from `like` (a trained domain) wherever they carry over
        (`fresh_parts`), the rest freshly initialised."""
        if domain.name in self.domains:
            return
        parts = self._parts(domain)
        if like is not None:
            trained = (self.act_in[like], self.act_out[like], self.type_out[like])
            fresh = fresh_parts(self.domains[like], domain)
            parts = tuple(
                new if name in fresh else copy.deepcopy(old)
                for name, old, new in zip(PARTS, trained, parts, strict=True)
            )
        self.act_in[domain.name], self.act_out[domain.name], self.type_out[domain.name] = parts
        self.domains[domain.name] = domain

    @property
    def domain(self) -> DomainInfo:
        return self.domains[self.active]

    @property
    def discrete(self) -> bool:
        return self.domain.action_kind == "discrete"

    def embed_action(self, prev: Tensor) -> Tensor:
        return self.act_in[self.active](prev)

    def action(self, x: Tensor) -> Tensor:
        return self.act_out[self.active](x)

    def types(self, x: Tensor) -> Tensor:
        return self.type_out[self.active](x)

    def has_action(self, prev: Tensor) -> Tensor:
        """Where the encoded a^c_{t-1} is a real action (False at t = 0: none yet)."""
        return prev < self.domain.action_dim if self.discrete else prev[..., -1] < 0.5

    def action_error(self, pred_prev: Tensor, prev: Tensor) -> Tensor:
        """e_t = ||â^c_{t-1} - a^c_{t-1}|| (probabilities vs one-hot when discrete); 0 at t = 0."""
        if self.discrete:
            n = self.domain.action_dim
            onehot = F.one_hot(prev.clamp(max=n - 1), n).to(pred_prev.dtype)
            err = (pred_prev.softmax(-1) - onehot).norm(dim=-1)
        else:
            err = (pred_prev - prev[..., :-1]).norm(dim=-1)
        return err * self.has_action(prev).to(err.dtype)

    def action_loss(self, pred: Tensor, target: Tensor) -> Tensor:
        """MSE for continuous partner actions, cross-entropy for discrete (paper Sec. Training)."""
        if self.discrete:
            return F.cross_entropy(pred.reshape(-1, pred.shape[-1]), target.reshape(-1))
        return F.mse_loss(pred, target)

    def encode_prev(self, prev: np.ndarray, first: np.ndarray) -> Tensor:
        """a^c_{t-1} as the model reads it; `first` marks t = 0 (no partner action seen)."""
        if self.discrete:
            idx = np.where(first, self.domain.action_dim, prev).astype(np.int64)
            return torch.from_numpy(idx)
        flag = first[..., None].astype(np.float32)
        vec = np.where(first[..., None], 0.0, prev).astype(np.float32)
        return torch.from_numpy(np.concatenate([vec, flag], axis=-1))

    def parameter_count(self, domain: str) -> int:
        own = [self.act_in[domain], self.act_out[domain], self.type_out[domain]]
        return sum(p.numel() for m in own for p in m.parameters())


PARTS = ("action embedding", "action decoder", "type head")  # DomainIO's per-domain parts


def fresh_parts(trained: DomainInfo, evaluated: DomainInfo) -> list[str]:
    """The per-domain parts a head trained on `trained` cannot carry to `evaluated`: the
    action embedding and decoder need the same action space (kind and size), the type head
    the same partner types in the same order (the same count of other types would be
    another meaning per row)."""
    same_actions = (trained.action_kind, trained.action_dim) == (
        evaluated.action_kind, evaluated.action_dim)
    same_types = trained.partner_types == evaluated.partner_types
    return [name for name, ok in zip(PARTS, (same_actions, same_actions, same_types),
                                     strict=True) if not ok]


class SequenceModel(nn.Module):
    """Base of every learned detector's head (see the module docstring for the protocol)."""

    privileged: ClassVar[bool] = False

    def __init__(self, io: DomainIO) -> None:
        super().__init__()
        self.io = io
        self.scan: Callable[..., Tensor] = linear_scan  # linear_scan_loop: naive reference

    def forward(self, z: Tensor, prev: Tensor, types: Tensor | None = None) -> HeadOutput:
        raise NotImplementedError

    def init_state(self) -> Any:
        raise NotImplementedError

    def step(
        self, state: Any, z: Tensor, prev: Tensor, context_t: Tensor | None = None
    ) -> tuple[HeadOutput, Any]:
        raise NotImplementedError

    def parameter_count(self) -> int:
        """Head parameters for the trained domain (the frozen backbone is not counted)."""
        total = sum(p.numel() for p in self.parameters())
        io_all = sum(p.numel() for p in self.io.parameters())
        return total - io_all + self.io.parameter_count(next(iter(self.io.domains)))
