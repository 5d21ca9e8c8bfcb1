"""Control conditions of the paper (Sec. "Baselines"): Oracle and No-Detection."""

from regime import hookimpl


@hookimpl
def regime_register_detectors(register):
    register("oracle", "regime.plugins.control.detectors:Oracle")
    register("no-detect", "regime.plugins.control.detectors:NoDetect")
