"""Overcooked cross-domain (paper Sec. "Overcooked cross-domain evaluation"): the domain and
its four partner types, registered lazily (overcooked-ai is imported only when used)."""

from regime import hookimpl

_MODULE = "regime.plugins.overcooked"


@hookimpl
def regime_register_domains(register):
    register("overcooked", f"{_MODULE}.env:Overcooked", extra="overcooked")


@hookimpl
def regime_register_partners(register):
    for name, cls in (
        ("reliable", "Reliable"),
        ("lazy", "Lazy"),
        ("saboteur", "Saboteur"),
        ("erratic", "Erratic"),
    ):
        register(name, f"{_MODULE}.partners:{cls}", domain="overcooked", extra="overcooked")
