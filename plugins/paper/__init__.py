"""The paper: its numbers (paper.yaml), its claims (claims.yaml) and its matrices, with the
commands that run them and set the paper beside our results (`regime reproduce`, `regime
report`). The generic metrics, tables and figures they read are the core-metrics plugin's.
"""

from regime import hookimpl

from . import matrices

_P = "regime.plugins.paper"


@hookimpl
def regime_register_commands(register):
    register("reproduce", f"{_P}.commands:reproduce")
    register("report", f"{_P}.commands:report")


@hookimpl
def regime_register_matrices(register):
    register(matrices.FULL_SET, matrices.full(), default=True)
    register(matrices.REDUCED_SET, matrices.reduced())
