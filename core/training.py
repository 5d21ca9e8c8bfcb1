"""The one training pipeline every learned detector uses, and the streaming base they share.

API for detector plugins (LIAM, BToM, BOCPD's GRU, the sequence models, UA-ToM):

- Subclass `LearnedDetector`; set `name`, `Config` (a subclass of `LearnedConfig`) and
  `code_version` (bump it when the model's maths changes: it is part of the checkpoint key);
  implement `build_model(domain, d_z) -> SequenceModel` (the untrained head for the training
  domain on d_z backbone features; `self.T` is the window). Inherited: `fit` (backbone
  fitting, checkpoint cache, the training loop), `init_untrained(fit)` (seeded weights, no
  training: latency benchmarks), `reset`/`step` (stream or window mode), `forward_episodes`
  (a batched full forward equal to streaming: fast validation scoring), `save`/`load` and
  `parameter_count`.
- A `SequenceModel` is an `nn.Module` with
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
- `DomainIO` holds the per-domain parts (action embedding, action decoder, type head) in
  ModuleDicts keyed by domain name, so one trained core runs on another domain (cross-domain
  cells): see docs/fidelity.md (detectors).
- `optimise(...)` is the loop itself (Adam, the paper's settings); `train_model` wraps it with
  the paper's objective L = L_act + lambda_type L_type + lambda_switch L_sw (+ model extras).
- `linear_scan(a, u, h0)` solves h_t = a_t * h_{t-1} + u_t as a chunked scan (O(sqrt T)
  vectorised steps, no per-step Python loop); `linear_scan_loop` is the naive reference the
  throughput benchmark compares against.
- Switch labels: s_t = 1 for t in [c + 1, c + k] after each change c of the schedule
  (k = `switch_width`; `switch_label="scored"`: only c = t_s): a^c_c is the first action of
  the new type and reaches a detector at c + 1 (core/interfaces.py).
- A backbone that can be trained implements `fit(episodes, fit)` and `cache_key`; it is fitted
  once per (domain, data, seed), cached, and frozen (`prepare_backbone`).
"""

from __future__ import annotations

import copy
import hashlib
import io
import math
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import Field
from torch import Tensor, nn

from regime.core.cache import read_verified, write_verified
from regime.core.dataset import EpisodeSet, Splits
from regime.core.episode import visible_step
from regime.core.fitting import FitContext
from regime.core.interfaces import (
    Backbone,
    Detector,
    DetectorOutput,
    DomainInfo,
    EpisodeContext,
    PluginConfig,
    Truth,
)
from regime.core.matrix import content_hash
from regime.core.seeding import derive_seed
from regime.core.versions import TRAINING_VERSION  # part of every checkpoint key

# --------------------------------------------------------------------------- scans


def linear_scan(a: Tensor, u: Tensor, h0: Tensor | None = None) -> Tensor:
    """h_t = a_t * h_{t-1} + u_t along dim 1, as a chunked scan: C = ceil(sqrt(T)) steps
    inside all chunks at once, then one carry per chunk, so O(sqrt(T)) vectorised steps
    instead of T, and no division (exact for any a, including a = 0)."""
    batch, steps = u.shape[:2]
    size = max(1, math.ceil(math.sqrt(steps)))
    n = math.ceil(steps / size)
    pad = n * size - steps
    if pad:
        spec = (0, 0) * (u.dim() - 2) + (0, pad)
        a, u = F.pad(a, spec), F.pad(u, spec)
    a = a.reshape(batch, n, size, *a.shape[2:])
    u = u.reshape(batch, n, size, *u.shape[2:])
    h, p = u[:, :, 0], a[:, :, 0]
    hs, ps = [h], [p]
    for c in range(1, size):  # within every chunk in parallel, from a zero state
        h = a[:, :, c] * h + u[:, :, c]
        p = p * a[:, :, c]
        hs.append(h)
        ps.append(p)
    local, decay = torch.stack(hs, 2), torch.stack(ps, 2)
    carry = torch.zeros_like(u[:, 0, 0]) if h0 is None else h0
    carries = []
    for k in range(n):  # the state entering each chunk
        carries.append(carry)
        carry = local[:, k, -1] + decay[:, k, -1] * carry
    out = local + decay * torch.stack(carries, 1).unsqueeze(2)
    return out.reshape(batch, n * size, *out.shape[3:])[:, :steps]


def linear_scan_loop(a: Tensor, u: Tensor, h0: Tensor | None = None) -> Tensor:
    """The same recurrence as a per-step Python loop (reference and benchmark baseline)."""
    h = torch.zeros_like(u[:, 0]) if h0 is None else h0
    out = []
    for t in range(u.shape[1]):
        h = a[:, t] * h + u[:, t]
        out.append(h)
    return torch.stack(out, dim=1)


# --------------------------------------------------------------------------- model protocol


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


# --------------------------------------------------------------------------- data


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


def sequence_data(
    data: EpisodeSet, backbone: nn.Module, io: DomainIO, switch_width: int,
    label: Literal["changes", "scored"] = "changes", truth_delay: int | None = 0,
) -> SequenceData:
    """Model tensors for an episode set; switch labels after every change of the schedule
    (e.g. Overcooked's divergence and its switch) or only after the scored one; the context
    a privileged model reads is what its Truth would carry (`truth_delay`)."""
    changes = data.change_times if label == "changes" else data.switch_times
    first = np.zeros(data.types.shape, dtype=bool)
    first[:, 0] = True
    return SequenceData(
        z=encode_backbone(backbone, data.obs),
        prev=io.encode_prev(data.previous_actions(), first),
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


# --------------------------------------------------------------------------- the loop


def optimise(
    module: nn.Module,
    loss_fn: Callable[[Any], Tensor],
    epoch_batches: Callable[[int], Iterator[Any]],
    training: dict[str, Any],
    progress: Callable[[str, int, int], None],
    stage: str,
    epochs: int | None = None,
    val_fn: Callable[[], float] | None = None,
) -> dict[str, Any]:
    """The training loop: Adam(lr, weight decay) from the matrix's `training` section
    (paper: lr 1e-3, wd 1e-4, 50 epochs), gradient norm clipped at 1. With `val_fn`, the
    weights with the lowest validation loss are kept."""
    epochs = epochs or int(training.get("epochs", 50))
    params = [p for p in module.parameters() if p.requires_grad]
    lr = float(training.get("lr", 1e-3))
    opt = torch.optim.Adam(params, lr=lr, weight_decay=float(training.get("weight_decay", 1e-4)))
    history: dict[str, Any] = {"train_loss": [], "val_loss": []}
    best, best_state = math.inf, None
    for epoch in range(epochs):
        module.train()
        total, count = 0.0, 0
        for batch in epoch_batches(epoch):
            loss = loss_fn(batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(params, 1.0)
            opt.step()
            total, count = total + float(loss.detach()), count + 1
        history["train_loss"].append(total / max(count, 1))
        if val_fn is not None:
            module.eval()
            with torch.no_grad():
                val = float(val_fn())
            history["val_loss"].append(val)
            if val < best:
                best, best_state = val, copy.deepcopy(module.state_dict())
        progress(stage, epoch + 1, epochs)
    if best_state is not None:
        module.load_state_dict(best_state)
        history["best_epoch"] = int(np.argmin(history["val_loss"]))
    module.eval()
    return history


def objective(
    model: SequenceModel, batch: dict, training: dict[str, Any], pos_weight: float
) -> tuple[Tensor, dict[str, float]]:
    """L = L_act + lambda_type L_type + lambda_switch L_sw (+ model extras), paper Sec.
    "Training objective"; the switch CE is a weighted binary CE (class balance). Labels reach
    the model only in training; a privileged model gets its context, never the labels."""
    types = batch["types"] if model.training else None
    context = {"context": batch["context"]} if model.privileged else {}
    out = model(batch["z"], batch["prev"], types, **context)
    l_act = model.io.action_loss(out.action, batch["actions"])
    l_type = F.cross_entropy(
        out.type_logits.reshape(-1, out.type_logits.shape[-1]), batch["types"].reshape(-1)
    )
    l_sw = F.binary_cross_entropy_with_logits(
        out.switch_logits,
        batch["switch"],
        pos_weight=torch.tensor(pos_weight, dtype=out.switch_logits.dtype),
    )
    loss = (
        l_act
        + float(training.get("lambda_type", 1.0)) * l_type
        + float(training.get("lambda_switch", 2.0)) * l_sw
    )
    parts = {"act": l_act.item(), "type": l_type.item(), "switch": l_sw.item()}
    for name, value in out.extra_loss.items():
        loss = loss + value
        parts[name] = value.item()
    return loss, parts


def train_model(
    model: SequenceModel,
    train: SequenceData,
    val: SequenceData | None,
    training: dict[str, Any],
    seed: int,
    progress: Callable[[str, int, int], None] = lambda s, d, t: None,
    stage: str = "train",
    window: int | None = None,
    pos_weight: float | None = None,
    epochs: int | None = None,
    select_best: bool = False,
) -> dict[str, Any]:
    """Fit `model` on `train` with the paper's objective; deterministic by `seed` on CPU."""
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    if pos_weight is None:  # balanced: n_neg / n_pos over the training labels
        pos = float(train.switch.sum())
        pos_weight = (train.switch.numel() - pos) / max(pos, 1.0)
    batch_size = int(training.get("batch_size", 64))

    def loss_fn(batch: dict) -> Tensor:
        return objective(model, batch, training, pos_weight)[0]

    def val_fn() -> float:
        assert val is not None
        losses = [
            objective(model, val.take(torch.arange(i, min(i + batch_size, len(val)))),
                      training, pos_weight)[0]
            for i in range(0, len(val), batch_size)
        ]
        return float(torch.stack(losses).mean())

    history = optimise(
        model,
        loss_fn,
        lambda epoch: batches(train, batch_size, generator, window),
        training,
        progress,
        stage,
        epochs=epochs,
        val_fn=val_fn if (select_best and val is not None) else None,
    )
    history["pos_weight"] = pos_weight
    if val is not None:
        model.eval()
        with torch.no_grad():
            history["final_val_loss"] = val_fn()
    return history


# --------------------------------------------------------------------------- checkpoints


def data_key(data: EpisodeSet) -> str:
    """The dataset's cache key, or a hash of its arrays for sets built in memory."""
    if data.key:
        return data.key
    h = hashlib.sha256()
    for arr in (data.obs, data.actions, data.types, data.switch_times, data.seeds):
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:16]


def save_state(module: nn.Module, path: Path) -> None:
    """A plain state_dict (no pickled objects), written atomically with its content hash."""
    buffer = io.BytesIO()
    torch.save(module.state_dict(), buffer)
    write_verified(path, buffer.getvalue())


def load_state(module: nn.Module, path: Path) -> bool:
    """Load a checkpoint; False (nothing loaded) when it is missing or fails its hash."""
    data = read_verified(path)
    if data is None:
        return False
    module.load_state_dict(torch.load(io.BytesIO(data), weights_only=True))
    return True


def prepare_backbone(backbone: Backbone, data: EpisodeSet, fit: FitContext) -> nn.Module:
    """Fit a trainable backbone once (it caches itself by content) and return it frozen."""
    if hasattr(backbone, "fit") and not getattr(backbone, "fitted", True):
        backbone.fit(data, fit)
    module = backbone.module()
    module.eval()
    for p in module.parameters():
        p.requires_grad_(False)
    return module


# --------------------------------------------------------------------------- detector base


class LearnedConfig(PluginConfig):
    """Options every learned detector shares (see docs/fidelity.md (detectors))."""

    mode: Literal["stream", "window"] = "stream"  # window: re-run over the last T steps
    window: int | None = Field(default=None, ge=2)  # T; None: training.window (paper T = 50)
    switch_width: int = Field(default=3, ge=1)  # k in the switch label s_t
    switch_label: Literal["changes", "scored"] = "changes"  # label every change, or t_s only
    switch_pos_weight: float | None = Field(default=None, gt=0)  # None: balanced
    # T-step windows (N * ceil(H / T) per epoch: one pass worth of steps, 4x the updates of
    # whole 200-step episodes at batch 64) or whole episodes from t = 0
    train_on: Literal["windows", "episodes"] = "windows"
    select: Literal["last", "best-val"] = "last"  # paper: the weights after the last epoch
    epochs: int | None = Field(default=None, ge=1)  # overrides training.epochs (tests)
    warmup: int = Field(default=0, ge=0)
    # cross-domain cells: evaluate even when per-domain parts cannot be carried over and would
    # be freshly (seeded) initialised; only the switch signal is then a transferred quantity
    fresh_heads: bool = False


class LearnedDetector(Detector):
    """A SequenceModel on a frozen backbone, trained by `train_model`, run step by step."""

    learned = True
    code_version: ClassVar[int] = 1
    Config = LearnedConfig

    def __init__(self, config: PluginConfig | None, domain: DomainInfo) -> None:
        super().__init__(config, domain)
        self.warmup = self.config.warmup
        self.model: SequenceModel | None = None
        self.history: dict[str, Any] = {}

    # -- to implement
    def build_model(self, domain: DomainInfo, d_z: int) -> SequenceModel:
        """The untrained head for `domain` (the training domain) on d_z backbone features."""
        raise NotImplementedError

    @classmethod
    def transfer_problem(cls, config: PluginConfig, trained: DomainInfo,
                         evaluated: DomainInfo) -> str | None:
        fresh = fresh_parts(trained, evaluated)
        if not fresh or config.fresh_heads:
            return None
        return (f"{cls.name} trained on {trained.name} cannot carry its {', '.join(fresh)} to "
                f"{evaluated.name}; they would be freshly initialised weights: expected "
                f"params.fresh_heads: true to evaluate them anyway")

    # -- setup
    def _window(self, fit: FitContext) -> int:
        return int(self.config.window or fit.training.get("window", 50))

    def _setup(self, fit: FitContext) -> None:
        if fit.backbone is None:
            raise ValueError(f"{self.name} is learned: it needs a backbone in FitContext")
        problem = self.transfer_problem(self.config, fit.train_domain, self.domain)
        if problem is not None:
            raise ValueError(problem)
        self.backbone = fit.backbone
        self.seed = derive_seed(fit.seed, self.name, "init")
        torch.manual_seed(self.seed)
        self.train_domain = fit.train_domain
        self.T = self._window(fit)
        self.model = self.build_model(fit.train_domain, int(fit.backbone.out_dim))
        self.model.eval()

    def _finish(self, fit: FitContext) -> None:
        """Input paths for the training domain and, in a cross-domain cell, the evaluation
        domain; `reset` picks the one of the episode's domain (the runner calibrates on the
        training domain's validation episodes and tests on the evaluation domain)."""
        assert self.model is not None
        self.backbones = {self.train_domain.name: self.backbone.module()}
        if self.domain.name != self.train_domain.name:
            # zero-shot: the core transfers; per-domain parts come from the trained domain
            # where they carry over, else a seeded init that `fresh_heads` must allow
            # (docs/fidelity.md (detectors))
            torch.manual_seed(derive_seed(self.seed, self.domain.name))
            self.model.io.add(self.domain, like=self.train_domain.name)
            eval_backbone = getattr(fit, "eval_backbone", None) or type(self.backbone)(
                self.backbone.config, self.domain
            )
            self.backbones[self.domain.name] = eval_backbone.module()
        for module in self.backbones.values():
            module.eval()
        self._use(self.domain)
        self.model.eval()

    def _use(self, domain: DomainInfo) -> None:
        if domain.name not in self.backbones:
            raise ValueError(f"{self.name} has no input path for domain {domain.name!r}; "
                             f"known: {sorted(self.backbones)}")
        self.active = domain
        self.model.io.active = domain.name
        self.backbone_module = self.backbones[domain.name]

    def init_untrained(self, fit: FitContext) -> None:
        """Build with seeded random weights and no training (latency benchmarks)."""
        self._setup(fit)
        self._finish(fit)

    def checkpoint_key(self, data: Splits, fit: FitContext) -> str:
        return content_hash(
            {
                "detector": self.name,
                "config": self.config.model_dump(mode="json"),
                "training": fit.training,
                "train": data_key(data.train),
                "val": data_key(data.val),
                "seed": fit.seed,
                "backbone": getattr(self.backbone, "cache_key", type(self.backbone).__name__),
                "train_domain": fit.train_domain.name,
                "code": [self.code_version, TRAINING_VERSION],
                "identity": fit.code,
            }
        )

    def fit(self, data: Splits, fit: FitContext) -> None:
        self._setup(fit)
        assert self.model is not None
        module = prepare_backbone(self.backbone, data.train, fit)
        path = Path(fit.cache_dir) / f"{self.name}-{self.checkpoint_key(data, fit)}.pt"
        if not load_state(self.model, path):
            cfg = self.config
            window = self.T if cfg.train_on == "windows" else None
            train = sequence_data(data.train, module, self.model.io, cfg.switch_width,
                                  cfg.switch_label, self.truth_delay)
            val = sequence_data(data.val, module, self.model.io, cfg.switch_width,
                                cfg.switch_label, self.truth_delay)
            self.history = train_model(
                self.model,
                train,
                val,
                fit.training,
                derive_seed(fit.seed, self.name, "train"),
                fit.progress,
                f"train {self.name}",
                window=window,
                pos_weight=cfg.switch_pos_weight,
                epochs=cfg.epochs,
                select_best=cfg.select == "best-val",
            )
            save_state(self.model, path)
        self.checkpoint = path
        self._finish(fit)

    def _bundle(self) -> nn.Module:
        assert self.model is not None
        return nn.ModuleDict({"model": self.model, "backbones": nn.ModuleDict(self.backbones)})

    def save(self, path: Path) -> None:
        """Head and the backbone it reads, as one plain state_dict."""
        save_state(self._bundle(), path)

    def load(self, path: Path) -> None:
        if not load_state(self._bundle(), path):
            raise FileNotFoundError(f"{path}: no verified checkpoint")
        self.model.eval()
        for module in self.backbones.values():
            module.eval()

    def parameter_count(self) -> int:
        return 0 if self.model is None else self.model.parameter_count()

    def forward_episodes(
        self, obs: np.ndarray, prev: np.ndarray, types: np.ndarray | None = None
    ) -> HeadOutput:
        """The full-sequence forward over whole episodes (N, H, ...) from t = 0, inputs encoded
        as `step` encodes them: streaming outputs equal this (tests), and it scores a
        validation set in one batch. `types` (per-step labels) become a privileged model's
        context as Truth would carry it; other models never see them."""
        assert self.model is not None
        first = np.zeros(obs.shape[:2], dtype=bool)
        first[:, 0] = True
        with torch.inference_mode():
            z = encode_backbone(self.backbone_module, obs)
            p = self.model.io.encode_prev(prev, first)
            if not self.model.privileged:
                return self.model(z, p)
            if types is None:
                raise ValueError(f"{self.name} is privileged: it needs the episodes' types")
            context = torch.from_numpy(visible_types(types, self.truth_delay))
            return self.model(z, p, context=context)

    # -- streaming
    def reset(self, context: EpisodeContext) -> None:
        assert self.model is not None, f"{self.name}: fit or init_untrained first"
        self._use(context.domain)
        self.t = 0
        self.state = self.model.init_state()
        self.buffer: deque[tuple[Tensor, Tensor, Tensor | None]] = deque(maxlen=self.T)

    def _prev(self, partner_action: np.ndarray | int | None) -> Tensor:
        io = self.model.io
        if io.discrete:
            value = io.domain.action_dim if partner_action is None else int(partner_action)
            return torch.tensor([value])
        vec = torch.zeros(1, io.domain.action_dim + 1)
        if partner_action is None:
            vec[0, -1] = 1.0
        else:
            vec[0, :-1] = torch.as_tensor(np.asarray(partner_action, dtype=np.float32))
        return vec

    def step(
        self, obs: np.ndarray, partner_action: np.ndarray | int | None, truth: Truth | None = None
    ) -> DetectorOutput:
        model = self.model
        context_t = None
        if model.privileged:
            if truth is None:
                raise RuntimeError(f"{self.name} is privileged: it needs the runner's Truth")
            context_t = torch.tensor([self.active.type_index(truth.partner_type)])
        with torch.inference_mode():
            z = self.backbone_module(torch.from_numpy(np.asarray(obs, dtype=np.float32))[None])
            prev = self._prev(partner_action)
            if self.config.mode == "window":
                self.buffer.append((z, prev, context_t))
                zs = torch.cat([b[0] for b in self.buffer])[None]
                ps = torch.cat([b[1] for b in self.buffer])[None]
                if context_t is None:
                    full = model(zs, ps)
                else:
                    full = model(zs, ps, context=torch.cat([b[2] for b in self.buffer])[None])
                out = _last(full)
            else:
                out, self.state = model.step(self.state, z, prev, context_t)
        self.t += 1
        return to_output(out, model.io.discrete)


def _last(out: HeadOutput) -> HeadOutput:
    return HeadOutput(
        action=out.action[:, -1],
        type_logits=out.type_logits[:, -1],
        switch_logits=out.switch_logits[:, -1],
        embedding=None if out.embedding is None else out.embedding[:, -1],
        internals={k: v[:, -1] for k, v in out.internals.items()},
    )


def to_output(out: HeadOutput, discrete: bool) -> DetectorOutput:
    """A step's HeadOutput (batch 1) as the runner's DetectorOutput."""
    action = out.action.reshape(-1)
    internals: dict[str, Any] = {}
    for k, v in out.internals.items():
        flat = v.reshape(-1)
        internals[k] = float(flat[0]) if flat.numel() == 1 else flat.tolist()
    return DetectorOutput(
        switch_prob=float(torch.sigmoid(out.switch_logits.reshape(-1)[0])),
        type_probs=out.type_logits.reshape(-1).softmax(-1).numpy(),
        action_pred=(action.softmax(-1) if discrete else action).numpy(),
        embedding=None if out.embedding is None else out.embedding.reshape(-1).numpy(),
        internals=internals,
    )
