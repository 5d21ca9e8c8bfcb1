"""ManiSkill shared-workspace domain: two Panda arms, four partner types (issue 3)."""

from regime import hookimpl

_PKG = "regime.plugins.maniskill"


@hookimpl
def regime_register_domains(register):
    register("maniskill", f"{_PKG}.domain:SharedWorkspace", extra="maniskill", default=True)


@hookimpl
def regime_register_partners(register):
    for name, cls in (
        ("helper", "Helper"),
        ("competitor", "Competitor"),
        ("blocker", "Blocker"),
        ("passive", "Passive"),
    ):
        register(name, f"{_PKG}.partners:{cls}", domain="maniskill", extra="maniskill")
