"""BToM (Baker et al. 2017) as a detector: Bayesian inverse planning over the partner's type.

Per-type action models (learned policies, Boltzmann-rational for discrete actions) are
trained by the shared pipeline; at run time a particle filter of 100 particles (paper Sec.
"Baselines") inverts them under a sticky type transition (switch probability rho per step).

Step t sees o_t and a^c_{t-1}: it scores a^c_{t-1} under each type's model evaluated at
step t-1, updates the filter, then evaluates the models at step t for the next prediction.
s_t is the posterior probability that the type changed within the last `recent` transitions
(recent = 1: P(theta_{t-1} != theta_{t-2} | a^c_0..a^c_{t-1}), the latest transition
Rao-Blackwellised over the particles' proposal; older ones from the particles' ages).
type_probs is the one-step predictive p(theta_t | a^c_0..a^c_{t-1}).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from pydantic import Field

from regime import (
    DetectorOutput,
    DomainInfo,
    DomainIO,
    EpisodeContext,
    FitContext,
    HeadOutput,
    LearnedConfig,
    LearnedDetector,
    SequenceModel,
    Splits,
    Truth,
    derive_seed,
)
from regime.plugins.agentmodels.filtering import ExactFilter, TypeParticleFilter, transition_matrix
from regime.plugins.agentmodels.nets import BToMModels


class BToMConfig(LearnedConfig):
    particles: int = Field(default=100, ge=1)  # paper Sec. "Baselines": 100 particles
    filter: Literal["particle", "exact"] = "particle"  # exact: the K-type forward filter
    rho: float = Field(default=0.01, gt=0, lt=1)  # per-step switch probability of the prior
    # s_t: P(a type change in the last `recent` steps), chosen on validation F1
    # (docs/fidelity.md, bench sweep)
    recent: int = Field(default=3, ge=1)
    temperature: float = Field(default=1.0, gt=0)  # Boltzmann temperature on the likelihood
    ess_fraction: float = Field(default=0.5, gt=0, le=1)  # resample when ESS < fraction * N
    # None: the width whose parameter count is closest to `params` for the domain's K types
    hidden: int | None = Field(default=None, ge=1)
    params: int = Field(default=232_000, ge=1)  # paper Table "Inference": BToM 232K
    layers: int = Field(default=2, ge=1)
    d_act: int = Field(default=16, ge=1)
    use_prev: bool = True  # the models also read a^c_{t-1}
    min_scale: float = Field(default=1e-3, gt=0)  # floor of the continuous likelihood scale


class BToM(LearnedDetector):
    name = "btom"
    Config = BToMConfig
    code_version = 1

    def _io(self, domain: DomainInfo, hidden: int) -> DomainIO:
        return DomainIO(domain, self.config.d_act, hidden, 1)  # no type head: the filter types

    def _width(self, domain: DomainInfo, d_z: int) -> int:
        """The width whose BToMModels.parameter_count() is closest to `params`, counted
        without building the K models."""
        c = self.config
        d_in = d_z + (c.d_act if c.use_prev else 0)
        io = self._io(domain, 1).parameter_count(domain.name)  # its readout grows by A per unit

        def count(h: int) -> int:
            per_type = (d_in + 1) * h + (c.layers - 1) * (h + 1) * h
            return len(domain.partner_types) * per_type + io + (h - 1) * domain.action_dim

        return min(range(1, 2049), key=lambda h: abs(count(h) - c.params))

    def build_model(self, domain: DomainInfo, d_z: int) -> SequenceModel:
        c = self.config
        hidden = c.hidden or self._width(domain, d_z)  # K models: the size depends on K
        return BToMModels(self._io(domain, hidden), d_z, hidden, c.layers, c.use_prev)

    @classmethod
    def transfer_problem(cls, config, trained: DomainInfo, evaluated: DomainInfo) -> str | None:
        if trained.partner_types != evaluated.partner_types:
            return (f"btom: its per-type models are {trained.name}'s types "
                    f"{list(trained.partner_types)}; expected the same types on "
                    f"{evaluated.name}, got {list(evaluated.partner_types)}")
        return super().transfer_problem(config, trained, evaluated)

    def fit(self, data: Splits, fit: FitContext) -> None:
        super().fit(data, fit)
        if fit.train_domain.action_kind == "continuous":
            with self.in_domain(self.train_domain):
                self._fit_scale(data)

    @torch.inference_mode()
    def _fit_scale(self, data: Splits) -> None:
        """Per-type, per-dimension residual scale (the Gaussian's MLE) on training steps."""
        model = self.model
        z, prev = self.encode_episodes(data.train.obs, data.train.previous_actions())
        per_type = model.per_type(z, prev)  # (N, H, K, A)
        types = torch.from_numpy(data.train.types)
        actions = torch.from_numpy(data.train.actions)
        for k in range(model.n_types):
            mask = types == k
            if mask.any():
                resid = actions[mask] - per_type[..., k, :][mask]
                scale = resid.pow(2).mean(0).sqrt().clamp_min(self.config.min_scale)
                model.log_scale[k] = scale.log()

    def reset(self, context: EpisodeContext) -> None:
        super().reset(context)
        k = len(self.domain.partner_types)
        self.trans = transition_matrix(k, self.config.rho)
        self.seed = context.seed
        self._start_filter(derive_seed(self.name, context.seed))
        self.previous: torch.Tensor | None = None  # per-type outputs at t - 1

    def _start_filter(self, seed: int) -> None:
        c = self.config
        k = len(self.domain.partner_types)
        if c.filter == "exact":
            self.filter = ExactFilter(k, c.rho, c.recent)
        else:
            self.filter = TypeParticleFilter(
                k, c.particles, c.rho, np.random.default_rng(seed), c.recent,
                ess_fraction=c.ess_fraction,
            )
        self.absorbed = False
        self.posterior = np.full(k, 1.0 / k)

    def _update(self, loglik: np.ndarray) -> float:
        self.posterior, change = self.filter.update(loglik)
        self.absorbed = True
        return change

    def _action(self, partner_action: np.ndarray | int) -> torch.Tensor:
        if self._discrete:
            return torch.tensor(int(partner_action))
        return torch.as_tensor(np.asarray(partner_action, dtype=np.float32))

    def _absorb(self, per_type: torch.Tensor, partner_action: np.ndarray | int) -> np.ndarray:
        """Score a^c_{t-1} under the models evaluated at t-1 and update the filter."""
        loglik = self.model.loglik(per_type, self._action(partner_action), self.config.temperature)
        loglik = loglik.double().numpy()
        self.change = self._update(loglik)
        return loglik

    def step(
        self, obs: np.ndarray, partner_action: np.ndarray | int | None, truth: Truth | None = None
    ) -> DetectorOutput:
        model = self.model
        self.change = 0.0
        loglik = np.zeros(model.n_types)
        z, prev = self.encode_step(obs, partner_action)
        with torch.inference_mode():
            if self.config.mode == "window":  # the filter re-run over the last T steps
                self.buffer.append((z, prev, partner_action))
                steps = list(self.buffer)
                zs = torch.cat([b[0] for b in steps])
                per_type = model.per_type(zs, torch.cat([b[1] for b in steps]))  # (n, K, A)
                self._start_filter(derive_seed(self.name, self.seed, self.t))
                for i in range(1, len(steps)):
                    loglik = self._absorb(per_type[i - 1], steps[i][2])
                self.previous = per_type[-1]
            else:
                if partner_action is not None and self.previous is not None:
                    loglik = self._absorb(self.previous, partner_action)
                self.previous = model.per_type(z, prev)[0]  # (K, A)
            predictive = self.posterior @ self.trans if self.absorbed else self.posterior
            if self._discrete:
                per_type_pred = (self.previous / self.config.temperature).softmax(-1).numpy()
            else:
                per_type_pred = self.previous.numpy()
        self.t += 1
        return DetectorOutput(
            switch_prob=self.change,
            type_probs=predictive,
            action_pred=predictive @ per_type_pred,
            embedding=np.asarray(self.posterior, dtype=np.float32),
            internals={"loglik": loglik.tolist(), "change": self.change},
        )

    def forward_episodes(
        self,
        obs: np.ndarray,
        prev: np.ndarray,
        types: np.ndarray | None = None,
        seeds: np.ndarray | None = None,
    ) -> HeadOutput:
        """Whole episodes: every type's model over all steps in one batch, then the filter over
        each episode's log-likelihoods (seeded as `reset` seeds it; `seeds` default 0).
        type_logits = log p(theta_t | ...), switch_logits = logit(s_t). Types are never read."""
        model = self.model
        with torch.inference_mode():
            per_type = model.per_type(*self.encode_episodes(obs, prev))  # (N, H, K, A)
            actions = torch.from_numpy(prev[:, 1:])
            loglik = model.loglik(per_type[:, :-1], actions, self.config.temperature).double()
        n, horizon = obs.shape[:2]
        probs = np.zeros((n, horizon, model.n_types))
        change = np.zeros((n, horizon))
        for i in range(n):
            seed = 0 if seeds is None else int(seeds[i])
            self.reset(EpisodeContext(self.domain, horizon, seed))
            probs[i, 0] = self.posterior
            for t in range(1, horizon):
                change[i, t] = self._update(loglik[i, t - 1].numpy())
                probs[i, t] = self.posterior @ self.trans
        if model.io.discrete:
            mix = np.einsum("nhk,nhka->nha", probs, (per_type / self.config.temperature)
                            .softmax(-1).double().numpy())
            action = torch.from_numpy(np.log(np.clip(mix, 1e-300, None)))
        else:
            action = torch.from_numpy(np.einsum("nhk,nhka->nha", probs, per_type.double().numpy()))
        change = np.clip(change, 1e-15, 1 - 1e-15)
        return HeadOutput(
            action=action,
            type_logits=torch.from_numpy(np.log(np.clip(probs, 1e-300, None))),
            switch_logits=torch.from_numpy(np.log(change) - np.log1p(-change)),
        )
