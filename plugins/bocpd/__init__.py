"""BOCPD baseline (paper Sec. "Baselines"): changepoints in a GRU's prediction errors."""

from regime import hookimpl


@hookimpl
def regime_register_detectors(register):
    register("bocpd", "regime.plugins.bocpd.detector:BOCPD")
