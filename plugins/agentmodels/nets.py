"""Torch heads of the agent-modelling baselines on backbone features z_t.

BToM: K per-type action models (one MLP each, batched), the generative policies that the
particle filter inverts. LIAM: a recurrent encoder over the ego's trajectory whose latent is
decoded into the partner's action and (a proxy of) its observation.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from regime import DomainIO, HeadOutput, SequenceModel


class TypeEnsemble(nn.Module):
    """K independent MLPs with ReLU, evaluated in one batched pass: (..., d) -> (..., K, out)."""

    def __init__(self, n_types: int, dims: list[int]) -> None:
        super().__init__()
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for d_in, d_out in zip(dims[:-1], dims[1:], strict=True):
            bound = 1.0 / math.sqrt(d_in)  # nn.Linear's default initialisation, per type
            w = torch.empty(n_types, d_in, d_out).uniform_(-bound, bound)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.empty(n_types, d_out).uniform_(-bound, bound)))

    def forward(self, x: Tensor) -> Tensor:
        h = torch.einsum("...i,kio->...ko", x, self.weights[0]) + self.biases[0]
        for w, b in zip(self.weights[1:], self.biases[1:], strict=True):
            h = torch.einsum("...ki,kio->...ko", torch.relu(h), w) + b
        return h


class BToMModels(SequenceModel):
    """Per-type action models p(a^c_t | z_t, a^c_{t-1}, theta): Boltzmann-rational (softmax over
    learned action values, temperature `temperature`) for discrete actions, a Gaussian around a
    learned mean with a per-type, per-dimension scale for continuous ones.

    In training, the action output is the true type's model (maximum likelihood of each type's
    policy on its own steps); in eval mode the uniform mixture, whatever `types` is. The type
    and switch outputs are constants, because BToM's belief comes from inverting these models
    with the particle filter, not from trained heads.
    """

    def __init__(self, io: DomainIO, d_z: int, hidden: int, layers: int, use_prev: bool):
        super().__init__(io)
        self.use_prev = use_prev
        n_types = len(io.domain.partner_types)
        d_in = d_z + (io.d_act if use_prev else 0)
        self.models = TypeEnsemble(n_types, [d_in] + [hidden] * layers)
        self.n_types = n_types
        # continuous likelihood scale per type and action dimension, fitted after training
        self.register_buffer("log_scale", torch.zeros(n_types, io.domain.action_dim))

    def per_type(self, z: Tensor, prev: Tensor) -> Tensor:
        """Every type's action output (mean or logits): (..., K, action_dim)."""
        x = torch.cat([z, self.io.embed_action(prev)], dim=-1) if self.use_prev else z
        return self.io.action(torch.relu(self.models(x)))

    def loglik(self, per_type: Tensor, action: Tensor, temperature: float) -> Tensor:
        """log p(action | theta) for each type: (..., K)."""
        if self.io.discrete:
            logp = (per_type / temperature).log_softmax(-1)
            return logp.gather(-1, action[..., None, None].expand(*logp.shape[:-1], 1))[..., 0]
        scale = self.log_scale.exp() * math.sqrt(temperature)
        err = (action[..., None, :] - per_type) / scale
        return (-0.5 * err**2 - scale.log() - 0.5 * math.log(2 * math.pi)).sum(-1)

    def forward(self, z: Tensor, prev: Tensor, types: Tensor | None = None) -> HeadOutput:
        out = self.per_type(z, prev)
        if self.training and types is not None:
            index = types[..., None, None].expand(*out.shape[:-2], 1, out.shape[-1])
            action = out.gather(-2, index)[..., 0, :]
        else:  # eval mode never reads labels: the uniform mixture (the validation loss)
            action = out.mean(-2)
        zeros = torch.zeros(*z.shape[:-1], self.n_types)
        return HeadOutput(action=action, type_logits=zeros, switch_logits=zeros[..., 0])

    def init_state(self) -> None:
        return None


class LIAMModel(SequenceModel):
    """LIAM (Papoudakis et al. 2021). Encoder: a GRU over what the ego sees (z_t and, with
    `use_prev`, the default, a^c_{t-1}). Latent l_t = tanh(W h_t). Decoders: the partner's
    action a^c_t (the shared objective's action term) and its observation proxy z_{t+1} (the
    extra reconstruction loss); type and switch heads read l_t."""

    def __init__(
        self,
        io: DomainIO,
        d_z: int,
        hidden: int,
        latent: int,
        decoder: int,
        use_prev: bool,
        recon_weight: float,
    ):
        super().__init__(io)
        self.use_prev = use_prev
        self.recon_weight = recon_weight
        self.hidden = hidden
        self.encoder = nn.GRU(d_z + (io.d_act if use_prev else 0), hidden, batch_first=True)
        self.to_latent = nn.Linear(hidden, latent)
        self.action_decoder = nn.Sequential(nn.Linear(latent, decoder), nn.ReLU())
        self.obs_decoder = nn.Sequential(
            nn.Linear(latent, decoder), nn.ReLU(), nn.Linear(decoder, d_z)
        )
        self.switch = nn.Linear(latent, 1)

    def _inputs(self, z: Tensor, prev: Tensor) -> Tensor:
        return torch.cat([z, self.io.embed_action(prev)], dim=-1) if self.use_prev else z

    def _outputs(self, h: Tensor) -> HeadOutput:
        latent = torch.tanh(self.to_latent(h))
        return HeadOutput(
            action=self.io.action(self.action_decoder(latent)),
            type_logits=self.io.types(latent),
            switch_logits=self.switch(latent).squeeze(-1),
            embedding=latent,
        )

    def forward(self, z: Tensor, prev: Tensor, types: Tensor | None = None) -> HeadOutput:
        h, _ = self.encoder(self._inputs(z, prev))
        out = self._outputs(h)
        if self.training and z.shape[1] > 1:
            recon = self.obs_decoder(out.embedding[:, :-1])
            loss = nn.functional.mse_loss(recon, z[:, 1:])
            out.extra_loss["recon"] = self.recon_weight * loss
        return out

    def init_state(self) -> Tensor:
        return torch.zeros(1, 1, self.hidden)

    def step(self, state, z, prev, context_t=None):
        h, state = self.encoder(self._inputs(z, prev)[:, None], state)
        return self._outputs(h[:, 0]), state
