"""Sequence-model baselines of the paper (Sec. "Baselines"): GRU, Transformer, Mamba, and the
privileged Context-Conditioned model, all trained through the one training pipeline."""

from regime import hookimpl


@hookimpl
def regime_register_detectors(register):
    register("gru", "regime.plugins.sequence.detectors:GRUDetector")
    register("transformer", "regime.plugins.sequence.detectors:TransformerDetector")
    register("mamba", "regime.plugins.sequence.detectors:MambaDetector")
    register("context-conditioned", "regime.plugins.sequence.detectors:ContextConditioned")
