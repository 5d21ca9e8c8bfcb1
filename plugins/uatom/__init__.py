"""UA-ToM (paper Sec. "UA-ToM Architecture"): selective-SSM belief, causal attention
re-anchoring, prediction-error evidence, EMA type prototypes, gated fusion."""

from regime import hookimpl


@hookimpl
def regime_register_detectors(register):
    register("ua-tom", "regime.plugins.uatom.detector:UAToM", default=True)
