"""Agent-modelling baselines (paper Sec. "Baselines"): LIAM and BToM, registered lazily."""

from regime import hookimpl


@hookimpl
def regime_register_detectors(register):
    register("liam", "regime.plugins.agentmodels.liam:LIAM")
    register("btom", "regime.plugins.agentmodels.btom:BToM")
