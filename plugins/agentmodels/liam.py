"""LIAM (Papoudakis et al. 2021) as a detector: local information agent modelling.

A recurrent encoder over the ego's own trajectory learns a latent that a decoder maps to the
partner's action and observation; type and switch heads read the latent (paper Sec.
"Baselines"). It trains through the shared pipeline (the shared objective plus the
reconstruction loss) and streams through LearnedDetector's O(1) GRU step.
"""

from __future__ import annotations

from pydantic import Field

from regime import DomainInfo, DomainIO, LearnedConfig, LearnedDetector, SequenceModel
from regime.plugins.agentmodels.nets import LIAMModel


class LIAMConfig(LearnedConfig):
    # sized for the paper's 215K (Table "Inference") with a^c_{t-1} in the input (211 without)
    hidden: int = Field(default=204, ge=1)
    latent: int = Field(default=64, ge=1)
    decoder: int = Field(default=128, ge=1)
    d_act: int = Field(default=16, ge=1)
    # the encoder reads [z_t; embed(a^c_{t-1})] like every learned baseline (paper: the same
    # data for all); False: z_t only, the partner's actions being decoder targets alone
    use_prev: bool = True
    recon_weight: float = Field(default=1.0, ge=0)  # weight of the observation reconstruction


class LIAM(LearnedDetector):
    name = "liam"
    Config = LIAMConfig
    code_version = 2  # 1 read z_t only by default (use_prev false, hidden 211)

    def build_model(self, domain: DomainInfo, d_z: int) -> SequenceModel:
        c = self.config
        io = DomainIO(domain, c.d_act, c.decoder, c.latent)
        return LIAMModel(io, d_z, c.hidden, c.latent, c.decoder, c.use_prev, c.recon_weight)
