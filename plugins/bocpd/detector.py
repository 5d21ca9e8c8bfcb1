"""BOCPD (Adams & MacKay 2007) on a GRU's standardised prediction errors (paper Sec.
"Baselines": Student-t observation model, hazard H = 1/100).

At step t the GRU's prediction of a^c_{t-1} (made at t-1) meets the action itself:
e_t = ||â^c_{t-1} - a^c_{t-1}|| (probabilities vs one-hot when discrete), transformed and
standardised with statistics of validation episodes, is the datum of the run-length recursion.
s_t = P(1 <= r_t <= k): posterior mass on a segment that began within the last k errors.
(P(r_t = 0) is the constant H, so it is never the signal.) The first k steps carry no
evidence of a long run, so the detector's warm-up is k + 1.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from pydantic import Field
from torch import Tensor

from regime import (
    DetectorOutput,
    DomainInfo,
    DomainIO,
    EpisodeContext,
    FitContext,
    HeadOutput,
    LearnedConfig,
    LearnedDetector,
    PluginConfig,
    SequenceModel,
    Splits,
    Truth,
)
from regime.plugins.bocpd.nets import GRUPredictor
from regime.plugins.bocpd.recursion import NormalGamma, RunLengthPosterior


class PriorConfig(PluginConfig):
    """Normal-Gamma prior of a segment's error mean and precision (standardised units)."""

    mu: float = 0.0
    kappa: float = Field(default=1.0, gt=0)
    alpha: float = Field(default=1.0, gt=0)
    beta: float = Field(default=1.0, gt=0)


class BOCPDConfig(LearnedConfig):
    hazard: float = Field(default=0.01, gt=0, lt=1)  # paper Sec. "Baselines": H = 1/100
    max_run: int = Field(default=300, ge=1)  # truncation of the run-length posterior
    # k in s_t = P(1 <= r_t <= k), chosen on validation F1 (docs/fidelity.md, bench sweep)
    short_run: int = Field(default=2, ge=1)
    transform: Literal["none", "log"] = "none"  # of e_t before standardising
    log_eps: float = Field(default=1e-3, gt=0)  # log(e_t + eps)
    prior: PriorConfig = PriorConfig()
    hidden: int = Field(default=145, ge=1)  # sized for the paper's 226K (Table "Inference")
    layers: int = Field(default=2, ge=1)
    d_act: int = Field(default=16, ge=1)


class BOCPD(LearnedDetector):
    name = "bocpd"
    Config = BOCPDConfig
    code_version = 1

    def __init__(self, config, domain: DomainInfo) -> None:
        super().__init__(config, domain)
        self.warmup = max(self.config.warmup, self.config.short_run + 1)

    def build_model(self, domain: DomainInfo, d_z: int) -> SequenceModel:
        c = self.config
        io = DomainIO(domain, c.d_act, c.hidden, c.hidden)
        return GRUPredictor(io, d_z, c.hidden, c.layers)

    # -- errors
    def _raw_errors(self, action: Tensor, prev: Tensor) -> np.ndarray:
        """f(e_t) for t >= 1 from a full forward: (N, H - 1)."""
        return self._transform(self.model.io.action_error(action[:, :-1], prev[:, 1:]).double())

    def _transform(self, e: Tensor) -> np.ndarray:
        e = e.numpy()
        return np.log(e + self.config.log_eps) if self.config.transform == "log" else e

    def _standardise(self, raw: np.ndarray) -> np.ndarray:
        return (raw - float(self.model.error_mean)) / float(self.model.error_std)

    def fit(self, data: Splits, fit: FitContext) -> None:
        """Train the GRU, then standardise its errors on the (training-domain) validation set;
        a cross-domain cell keeps these statistics."""
        super().fit(data, fit)
        with self.in_domain(self.train_domain), torch.inference_mode():
            z, prev = self.encode_episodes(data.val.obs, data.val.previous_actions())
            raw = self._raw_errors(self.model(z, prev).action, prev)
        self.model.error_mean.fill_(float(raw.mean()))
        self.model.error_std.fill_(max(float(raw.std()), 1e-6))

    # -- streaming
    def _posterior(self) -> RunLengthPosterior:
        c = self.config
        return RunLengthPosterior(c.hazard, NormalGamma(**c.prior.model_dump()), c.max_run)

    def reset(self, context: EpisodeContext) -> None:
        super().reset(context)
        self.runs = self._posterior()
        self.last_action: Tensor | None = None
        self.scale = float(self.model.error_mean), float(self.model.error_std)

    def step(
        self, obs: np.ndarray, partner_action: np.ndarray | int | None, truth: Truth | None = None
    ) -> DetectorOutput:
        z, prev = self.encode_step(obs, partner_action)
        internals: dict = {}
        s = 0.0
        if partner_action is not None and self.last_action is not None:
            with torch.inference_mode():
                e = self.model.io.action_error(self.last_action, prev).double()
            mean, std = self.scale  # `_standardise`'s arithmetic, on this step's datum
            x = float((self._transform(e)[0] - mean) / std)
            self.runs.update(x)
            s = self.runs.short_run_mass(self.config.short_run)
            internals = {"error": e.item(), "x": x, "map_run": self.runs.map_run()}
        out = self.head_step(z, prev)  # the GRU's step, or its re-run over the last T steps
        self.last_action = out.action
        self.t += 1
        return DetectorOutput(
            switch_prob=s,
            type_probs=out.type_logits.softmax(-1).numpy()[0],
            action_pred=(out.action.softmax(-1) if self._discrete else out.action).numpy()[0],
            embedding=out.embedding.numpy()[0],
            internals=internals,
        )

    def forward_episodes(
        self, obs: np.ndarray, prev: np.ndarray, types: np.ndarray | None = None
    ) -> HeadOutput:
        """The GRU over whole episodes, then the recursion over each episode's errors;
        switch_logits = logit(s_t), so streaming equals this through the sigmoid."""
        with torch.inference_mode():
            z, p = self.encode_episodes(obs, prev)
            out = self.model(z, p)
        x = self._standardise(self._raw_errors(out.action, p))
        s = np.zeros(obs.shape[:2])
        for n in range(len(obs)):
            runs = self._posterior()
            for t in range(1, obs.shape[1]):
                runs.update(x[n, t - 1])
                s[n, t] = runs.short_run_mass(self.config.short_run)
        s = np.clip(s, 1e-15, 1 - 1e-15)
        out.switch_logits = torch.from_numpy(np.log(s) - np.log1p(-s))
        return out
