"""The state backbone: a frozen MLP over the domain's observation vector (the paper's VLA
stands in; see docs/fidelity.md (detectors) for how an image backbone plugs in)."""

from regime import hookimpl


@hookimpl
def regime_register_backbones(register):
    register("state-mlp", "regime.plugins.backbones.state:StateBackbone", default=True)
