"""The learned-detector base: fitting through the one training loop, and streaming.

Subclass `LearnedDetector`; set `name`, `Config` (a subclass of `LearnedConfig`) and
`code_version` (bump it when the model's maths changes: it is part of the checkpoint key);
implement `build_model(domain, d_z) -> SequenceModel` (the untrained head for the training
domain on d_z backbone features; `self.T` is the window). Inherited: `fit` (backbone
fitting, checkpoint cache, the training loop), `init_untrained(fit)` (seeded weights, no
training: latency benchmarks), `reset`/`step` (stream or window mode), `forward_episodes`
(a batched full forward equal to streaming: fast validation scoring), `save`/`load` and
`parameter_count`. A detector that post-processes its head overrides `step` and composes
`encode_step` and `head_step` (`encode_episodes` for whole episodes, `in_domain` for the
training domain's inputs after a cross-domain fit).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field
from torch import Tensor, nn

from regime.core.dataset import Splits
from regime.core.fitting import FitContext
from regime.core.interfaces import (
    Detector,
    DetectorOutput,
    DomainInfo,
    EpisodeContext,
    PluginConfig,
    Truth,
)
from regime.core.matrix import content_hash
from regime.core.seeding import derive_seed
from regime.core.training.checkpoints import (
    data_key,
    load_history,
    load_state,
    prepare_backbone,
    save_history,
    save_state,
)
from regime.core.training.data import model_inputs, sequence_data, visible_types
from regime.core.training.loop import seeded, train_model
from regime.core.training.model import HeadOutput, SequenceModel, fresh_parts
from regime.core.versions import TRAINING_VERSION  # part of every checkpoint key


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
        self.train_domain = fit.train_domain
        self.T = self._window(fit)
        with seeded(self.seed):  # the model's initial weights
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
            with seeded(derive_seed(self.seed, self.domain.name)):
                self.model.io.add(self.domain, like=self.train_domain.name)
            eval_backbone = fit.eval_backbone or type(self.backbone)(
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
        self._discrete = self.model.io.discrete  # read by every step
        self._prev_none = self.model.io.domain.action_dim  # a^c_{t-1}'s "none yet" index/flag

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
        history_path = path.with_suffix(".history.json")
        history = load_history(history_path)
        # a fit asked for validation curves that its cached history lacks is redone (the
        # weights come out identical: recording them changes nothing the training reads)
        redo = fit.curves and not (history or {}).get("terms", {}).get("val")
        self.fit_cached = not redo and load_state(self.model, path)
        if not self.fit_cached:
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
                curves=fit.curves,
            )
            save_state(self.model, path)
            save_history(self.history, history_path)
        else:
            self.history = history or {}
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

    def encode_episodes(self, obs: np.ndarray, prev: np.ndarray) -> tuple[Tensor, Tensor]:
        """Whole episodes (N, H, ...) from t = 0 as the model reads them, through the active
        domain's backbone: z (N, H, d_z) and the encoded a^c_{t-1} (`prev[:, 0]` is unused:
        no partner action yet). `encode_step` encodes one step the same way."""
        assert self.model is not None
        return model_inputs(self.backbone_module, self.model.io, obs, prev)

    @contextmanager
    def in_domain(self, domain: DomainInfo) -> Iterator[None]:
        """`domain`'s backbone and per-domain parts inside the block (e.g. statistics fitted
        on the training domain after `fit`, in a cross-domain cell); the episode's after."""
        previous = self.active
        self._use(domain)
        try:
            yield
        finally:
            self._use(previous)

    def forward_episodes(
        self, obs: np.ndarray, prev: np.ndarray, types: np.ndarray | None = None
    ) -> HeadOutput:
        """The full-sequence forward over whole episodes (N, H, ...) from t = 0, inputs encoded
        as `step` encodes them: streaming outputs equal this (tests), and it scores a
        validation set in one batch. `types` (per-step labels) become a privileged model's
        context as Truth would carry it; other models never see them."""
        assert self.model is not None
        with torch.inference_mode():
            z, p = self.encode_episodes(obs, prev)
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

    def encode_step(
        self, obs: np.ndarray, partner_action: np.ndarray | int | None
    ) -> tuple[Tensor, Tensor]:
        """One step's model inputs, encoded as `encode_episodes` encodes a whole episode:
        z_t (1, d_z) and a^c_{t-1} as (1, A+1) float or (1,) long (None: no action yet)."""
        with torch.inference_mode():
            return self._encode(obs, partner_action)

    def _encode(self, obs: np.ndarray, partner_action: np.ndarray | int | None
                ) -> tuple[Tensor, Tensor]:
        """`encode_step` inside inference mode: `DomainIO.encode_prev`'s values for one step,
        built without its batch machinery."""
        z = self.backbone_module(torch.from_numpy(np.asarray(obs, dtype=np.float32))[None])
        n = self._prev_none
        if self._discrete:
            return z, torch.tensor([n if partner_action is None else int(partner_action)])
        prev = np.zeros((1, n + 1), np.float32)
        if partner_action is None:
            prev[0, n] = 1.0
        else:
            prev[0, :n] = partner_action
        return z, torch.from_numpy(prev)

    def head_step(self, z: Tensor, prev: Tensor, context_t: Tensor | None = None) -> HeadOutput:
        """The head's (1, ...) output at this step, advancing the episode's state: `model.step`
        in stream mode, the full forward over the last T steps in window mode. Detectors that
        post-process the head (BOCPD) call it from their own `step`."""
        with torch.inference_mode():
            return self._head(z, prev, context_t)

    def _head(self, z: Tensor, prev: Tensor, context_t: Tensor | None) -> HeadOutput:
        model = self.model
        if self.config.mode == "stream":
            out, self.state = model.step(self.state, z, prev, context_t)
            return out
        self.buffer.append((z, prev, context_t))
        zs = torch.cat([b[0] for b in self.buffer])[None]
        ps = torch.cat([b[1] for b in self.buffer])[None]
        if context_t is None:
            return _last(model(zs, ps))
        return _last(model(zs, ps, context=torch.cat([b[2] for b in self.buffer])[None]))

    def step(
        self, obs: np.ndarray, partner_action: np.ndarray | int | None, truth: Truth | None = None
    ) -> DetectorOutput:
        context_t = None
        if self.model.privileged:
            if truth is None:
                raise RuntimeError(f"{self.name} is privileged: it needs the runner's Truth")
            context_t = torch.tensor([self.active.type_index(truth.partner_type)])
        with torch.inference_mode():  # once per step: encode, head and output inside
            out = self._head(*self._encode(obs, partner_action), context_t)
            self.t += 1
            return to_output(out, self._discrete)


def _last(out: HeadOutput) -> HeadOutput:
    return HeadOutput(
        action=out.action[:, -1],
        type_logits=out.type_logits[:, -1],
        switch_logits=out.switch_logits[:, -1],
        embedding=None if out.embedding is None else out.embedding[:, -1],
        internals={k: v[:, -1] for k, v in out.internals.items()},
    )


def to_output(out: HeadOutput, discrete: bool) -> DetectorOutput:
    """A step's HeadOutput (batch 1) as the runner's DetectorOutput: each conversion one op
    on the head's own (1, ...) tensors (the same values as on their flattened views)."""
    return DetectorOutput(
        switch_prob=torch.sigmoid(out.switch_logits).item(),
        type_probs=out.type_logits.softmax(-1).numpy().reshape(-1),
        action_pred=(out.action.softmax(-1) if discrete else out.action).numpy().reshape(-1),
        embedding=None if out.embedding is None else out.embedding.numpy().reshape(-1),
        internals={k: v.item() if v.numel() == 1 else v.reshape(-1).tolist()
                   for k, v in out.internals.items()},
    )
