"""LIAM (Papoudakis et al. 2021) as a detector: local information agent modelling.

A recurrent encoder over the ego's own trajectory learns a latent that a decoder maps to the
partner's action and observation; type and switch heads read the latent (paper Sec.
"Baselines"). It trains through the shared pipeline (the shared objective plus the
reconstruction loss) and streams through LearnedDetector's O(1) GRU step.
"""

from __future__ import annotations

from pydantic import Field

from regime import DomainInfo
from regime.core.training import DomainIO, LearnedConfig, LearnedDetector, SequenceModel
from regime.plugins.agentmodels.nets import LIAMModel


class LIAMConfig(LearnedConfig):
    hidden: int = Field(default=211, ge=1)  # sized for the paper's 215K (Table "Inference")
    latent: int = Field(default=64, ge=1)
    decoder: int = Field(default=128, ge=1)
    d_act: int = Field(default=16, ge=1)
    # LIAM's encoder reads the agent's local trajectory; the partner's actions are decoder
    # targets. True also feeds the observed a^c_{t-1} to the encoder.
    use_prev: bool = False
    recon_weight: float = Field(default=1.0, ge=0)  # weight of the observation reconstruction


class LIAM(LearnedDetector):
    name = "liam"
    Config = LIAMConfig
    code_version = 1

    def build_model(self, domain: DomainInfo, d_z: int) -> SequenceModel:
        c = self.config
        io = DomainIO(domain, c.d_act, c.decoder, c.latent)
        return LIAMModel(io, d_z, c.hidden, c.latent, c.decoder, c.use_prev, c.recon_weight)
