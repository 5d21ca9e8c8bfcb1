"""The sequence baselines as detectors. Sizes default to the paper's parameter counts
(Table "Inference"), counted on the head without the frozen backbone; see
docs/fidelity.md (detectors) for where the paper's layer sizes and counts disagree."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from regime import DomainInfo, DomainIO, LearnedConfig, LearnedDetector, SequenceModel
from regime.plugins.sequence.models import ContextGRUHead, GRUHead, MambaHead, TransformerHead


class GRUConfig(LearnedConfig):
    # paper: 2 layers, 128 hidden, 119K params; 2 x 128 alone has >= 149K, so the hidden size
    # is set to meet the parameter count (docs/fidelity.md (detectors))
    hidden: int = Field(default=100, ge=1)
    layers: int = Field(default=2, ge=1)
    d_act: int = Field(default=16, ge=1)


class GRUDetector(LearnedDetector):
    name = "gru"
    Config = GRUConfig

    def build_model(self, domain: DomainInfo, d_z: int) -> SequenceModel:
        c = self.config
        io = DomainIO(domain, c.d_act, c.hidden, c.hidden)
        return GRUHead(io, d_z, c.hidden, c.layers)


class TransformerConfig(LearnedConfig):
    d_model: int = Field(default=64, ge=4)  # paper: 64-d
    layers: int = Field(default=4, ge=1)  # paper: 4 layers
    heads: int = Field(default=4, ge=1)  # paper: 4 heads
    ff: int = Field(default=816, ge=1)  # feed-forward width chosen for the paper's 496K
    attn_window: int | None = Field(default=None, ge=1)  # None: training.window (T = 50)
    d_act: int = Field(default=16, ge=1)


class TransformerDetector(LearnedDetector):
    name = "transformer"
    Config = TransformerConfig

    def build_model(self, domain: DomainInfo, d_z: int) -> SequenceModel:
        c = self.config
        io = DomainIO(domain, c.d_act, c.d_model, c.d_model)
        window = c.attn_window or self.T
        return TransformerHead(io, d_z, c.d_model, c.layers, c.heads, c.ff, window)


class MambaDetectorConfig(LearnedConfig):
    d_model: int = Field(default=128, ge=4)  # with d_state 16: 245K (paper: 261K)
    layers: int = Field(default=2, ge=1)
    d_state: int = Field(default=16, ge=1)  # 24 meets 261K but trains 2x slower on CPU
    expand: int = Field(default=2, ge=1)
    d_conv: int = Field(default=4, ge=1)
    d_act: int = Field(default=16, ge=1)
    # training's selective scan: stepwise (plugins/sequence/scan.py) or mambapy's parallel
    # scan (the same maths, other float rounding, 4x slower on CPU; docs/fidelity.md)
    scan: Literal["stepwise", "parallel"] = "stepwise"


class MambaDetector(LearnedDetector):
    name = "mamba"
    Config = MambaDetectorConfig
    code_version = 2  # 1 trained with mambapy's parallel scan (the same maths, other rounding)

    def build_model(self, domain: DomainInfo, d_z: int) -> SequenceModel:
        c = self.config
        io = DomainIO(domain, c.d_act, c.d_model, c.d_model)
        return MambaHead(io, d_z, c.d_model, c.layers, c.d_state, c.expand, c.d_conv, c.scan)


class ContextConfig(LearnedConfig):
    hidden: int = Field(default=153, ge=1)  # sized for the paper's 259K
    layers: int = Field(default=2, ge=1)
    d_type: int = Field(default=16, ge=1)
    d_act: int = Field(default=16, ge=1)
    # initial: the episode's initial partner type (the context before anything switched);
    # delayed: the type of step t - delay, the Oracle's observability delay (docs/fidelity.md)
    context: Literal["initial", "delayed"] = "initial"
    delay: int = Field(default=1, ge=1)


class ContextConditioned(LearnedDetector):
    """Privileged control: a GRU that is also given the partner's context type, through Truth
    (`truth_delay`): never t_s, and never a type before it is observable."""

    name = "context-conditioned"
    Config = ContextConfig
    privileged = True
    code_version = 2  # 1 read the per-step ground-truth type

    def __init__(self, config, domain: DomainInfo) -> None:
        super().__init__(config, domain)
        self.truth_delay = None if self.config.context == "initial" else self.config.delay

    def build_model(self, domain: DomainInfo, d_z: int) -> SequenceModel:
        c = self.config
        io = DomainIO(domain, c.d_act, c.hidden, c.hidden)
        return ContextGRUHead(io, d_z, c.hidden, c.layers, c.d_type)
