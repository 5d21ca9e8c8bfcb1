"""Adapters: a detector's belief -> the ego's strategy weights."""

from regime import hookimpl


@hookimpl
def regime_register_adapters(register):
    register("belief", "regime.plugins.adapters.belief:BeliefAdapter", default=True)
    register("fixed", "regime.plugins.adapters.fixed:FixedAdapter")
