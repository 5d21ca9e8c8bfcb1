"""UA-ToM as a detector; defaults give the paper's 992K-parameter module (Sec. "UA-ToM
Architecture"), counted on the head without the frozen backbone."""

from __future__ import annotations

from pydantic import Field

from regime import DomainInfo, DomainIO, LearnedConfig, LearnedDetector, SequenceModel
from regime.plugins.uatom.model import UAToMHead


class UAToMConfig(LearnedConfig):
    d_model: int = Field(default=288, ge=8)  # one width for x, b, c, h (sized for 992K)
    heads: int = Field(default=4, ge=1)
    attn_window: int | None = Field(default=None, ge=1)  # W; None: training.window (50)
    d_act: int = Field(default=16, ge=1)
    d_error: int = Field(default=16, ge=1)  # psi(e_t) width
    alpha: float = Field(default=0.95, ge=0, lt=1)  # prototype EMA (per training batch)
    tau: float = Field(default=0.1, gt=0)  # prototype cross-entropy temperature
    lambda_proto: float = Field(default=0.1, ge=0)
    lambda_ms: float = Field(default=0.1, ge=0)  # multi-scale {1,5,20} regulariser
    # ablations (paper Table "Ablation"): each False removes one pathway
    prediction_error: bool = True
    causal_attention: bool = True
    selective_ssm: bool = True
    contrastive_memory: bool = True
    integration_layer: bool = True
    return_attention: bool = False  # attention weights in internals (slower)


class UAToM(LearnedDetector):
    name = "ua-tom"
    Config = UAToMConfig
    code_version = 2  # 1: e = ||a^c_{t-1}|| at a training (or window-mode) window's start

    def build_model(self, domain: DomainInfo, d_z: int) -> SequenceModel:
        c = self.config
        io = DomainIO(domain, c.d_act, 2 * c.d_model, c.d_model)
        return UAToMHead(
            io, d_z, c.d_model, c.heads, c.attn_window or self.T, c.d_error, c.alpha, c.tau,
            c.lambda_proto, c.lambda_ms,
            use_error=c.prediction_error, use_attention=c.causal_attention,
            use_ssm=c.selective_ssm, use_memory=c.contrastive_memory,
            use_integration=c.integration_layer, return_attention=c.return_attention,
        )
