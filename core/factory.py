"""Build live components from resolved cell specs and the registry."""

from __future__ import annotations

from typing import Any

from regime.core.interfaces import Adapter, DomainInfo, Environment, truth_delay_problem
from regime.core.registry import PluginError, Registry


def make_environment(domain: dict[str, Any], registry: Registry) -> Environment:
    """An Environment with its partner policies, from a resolved domain spec."""
    cls = registry.get("domain", domain["name"])
    partners = {}
    for name in domain["partners"]:
        pcls = registry.get("partner", name, domain=domain["name"])
        partners[name] = pcls()
    return cls(cls.Config.model_validate(domain.get("options", {})), partners)


def make_plugin(kind: str, ref: dict[str, Any], registry: Registry, domain: DomainInfo) -> Any:
    """A detector, adapter or backbone from {"name", "params"} for a domain."""
    cls = registry.get(kind, ref["name"])
    plugin = cls(cls.Config.model_validate(ref.get("params", {})), domain)
    if kind == "detector" and (problem := truth_delay_problem(plugin)) is not None:
        raise PluginError(problem)
    return plugin


def make_adapter(ref: dict[str, Any], registry: Registry, domain: DomainInfo) -> Adapter:
    return make_plugin("adapter", ref, registry, domain)
