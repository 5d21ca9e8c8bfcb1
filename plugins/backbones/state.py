"""o_t -> z_t: standardise, two-layer MLP, parameter-free LayerNorm; trained once, then frozen.

The paper's backbone is a frozen 7B VLA whose features z_t the detector heads read. Here the
observation is a state vector, so the backbone is an MLP trained (once per domain, data and
seed, cached by content) to predict the partner's next action a^c_t from o_t alone: its
features are what in the observation is predictive of partner behaviour, learned without type
or switch labels. The LayerNorm puts every domain's z on one scale, so one detector core can
read z from another domain's backbone (cross-domain cells).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import Field
from torch import nn

from regime import (
    Backbone,
    DomainInfo,
    EpisodeSet,
    FitContext,
    PluginConfig,
    content_hash,
    data_key,
    derive_seed,
    load_state,
    optimise,
    save_state,
)


class StateBackboneConfig(PluginConfig):
    hidden: int = Field(default=128, ge=1)
    out_dim: int = Field(default=64, ge=1)
    epochs: int = Field(default=10, ge=1)
    batch_size: int = Field(default=256, ge=1)
    lr: float = Field(default=1e-3, gt=0)


class StateEncoder(nn.Module):
    def __init__(self, obs_dim: int, hidden: int, out_dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(obs_dim))
        self.register_buffer("std", torch.ones(obs_dim))
        self.net = nn.Sequential(
            nn.Linear(obs_dim, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, out_dim)
        )
        self.out_dim = out_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        first, last = self.net[0], self.net[2]  # functional calls: this runs every step
        x = F.linear((obs - self.mean) / self.std, first.weight, first.bias)
        z = F.linear(F.gelu(x, approximate="tanh"), last.weight, last.bias)
        return F.layer_norm(z, (self.out_dim,))


class StateBackbone(Backbone):
    name = "state-mlp"
    Config = StateBackboneConfig
    code_version = 3  # part of the cache key and of every learned cell's identity

    def __init__(self, config: PluginConfig | None, domain: DomainInfo) -> None:
        super().__init__(config, domain)
        self.out_dim = self.config.out_dim
        self.encoder = self._encoder(derive_seed(self.name, domain.name))
        self.fitted = False
        self.cache_key = content_hash(
            {"backbone": self.name, "config": self.config.model_dump(), "domain": domain.name,
             "version": self.code_version, "fitted": False}
        )

    def module(self) -> nn.Module:
        return self.encoder

    def _encoder(self, seed: int) -> StateEncoder:
        """A freshly initialised encoder from `seed`, leaving the global RNG as it was."""
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            return StateEncoder(self.domain.obs_dim, self.config.hidden, self.config.out_dim)

    def fit(self, data: EpisodeSet, fit: FitContext) -> None:
        """Behaviour model of the partner: z_t -> a^c_t, trained once and cached."""
        cfg = self.config
        self.cache_key = content_hash(
            {"backbone": self.name, "config": cfg.model_dump(), "domain": self.domain.name,
             "data": data_key(data), "seed": fit.seed, "version": self.code_version,
             "identity": fit.code.get("backbone")}
        )
        path = Path(fit.cache_dir) / f"backbone-{self.name}-{self.cache_key}.pt"
        if not load_state(self.encoder, path):
            self._train(data, fit)
            save_state(self.encoder, path)
        self.encoder.eval()
        self.fitted = True

    def _train(self, data: EpisodeSet, fit: FitContext) -> None:
        seed = derive_seed(fit.seed, self.name, self.domain.name)
        self.encoder.load_state_dict(self._encoder(seed).state_dict())  # init from the seed
        # the probe's initial weights come from the seed alone, and the caller's global
        # generator is left as it was (nn.Linear draws from torch's global generator)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            obs = torch.from_numpy(data.obs.reshape(-1, data.obs.shape[-1]).astype(np.float32))
            self.encoder.mean.copy_(obs.mean(0))
            self.encoder.std.copy_(obs.std(0).clamp_min(1e-3))
            discrete = self.domain.action_kind == "discrete"
            flat = (-1,) if discrete else (-1, data.actions.shape[-1])
            actions = torch.from_numpy(data.actions.reshape(flat))
            probe = nn.Linear(self.out_dim, self.domain.action_dim)
            model = nn.ModuleDict({"encoder": self.encoder, "probe": probe})
            generator = torch.Generator().manual_seed(seed)

            def epoch_batches(epoch: int) -> Any:
                order = torch.randperm(len(obs), generator=generator)
                for i in range(0, len(obs), self.config.batch_size):
                    idx = order[i : i + self.config.batch_size]
                    yield obs[idx], actions[idx]

            def loss_fn(batch: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
                x, a = batch
                pred = probe(self.encoder(x))
                return F.cross_entropy(pred, a) if discrete else F.mse_loss(pred, a)

            optimise(
                model,
                loss_fn,
                epoch_batches,
                {"lr": self.config.lr, "weight_decay": 0.0},
                fit.progress,
                f"backbone {self.name}",
                epochs=self.config.epochs,
            )
