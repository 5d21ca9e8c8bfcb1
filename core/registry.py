"""Plugin discovery: one plugin manager, entry points loaded one by one, each guarded.

Built-in plugins are entry points of the `regime` distribution and come through exactly the
same path as a third party's. A plugin that fails to import, or whose hook raises, is
recorded with its distribution and cause; the rest keep working. Two components of one kind
with one name are an error naming both providers.
"""

from __future__ import annotations

import importlib
import importlib.metadata as md
import traceback
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import pluggy

from regime.core import hookspecs

ENTRY_POINT_GROUP = "regime"

# kind -> hook name
KINDS: dict[str, str] = {
    "domain": "regime_register_domains",
    "partner": "regime_register_partners",
    "detector": "regime_register_detectors",
    "adapter": "regime_register_adapters",
    "backbone": "regime_register_backbones",
    "metric": "regime_register_metrics",
    "table": "regime_register_tables",
    "plot": "regime_register_plots",
}


class PluginError(Exception):
    """A plugin problem a user can act on (unknown name, duplicate, failed import)."""


@dataclass
class Component:
    kind: str
    name: str
    target: Any  # a class/callable, or "module:attr"
    provider: str  # distribution name (or "<module>" for plugins registered by hand)
    plugin: str  # entry-point / plugin name
    meta: dict[str, Any] = field(default_factory=dict)
    status: str = "ok"
    _loaded: Any = None

    def load(self) -> Any:
        """The component itself, importing a lazy target on first use."""
        if self.status != "ok":
            raise PluginError(f"{self.kind} {self.name!r} from {self.provider}: {self.status}")
        if self._loaded is None:
            if isinstance(self.target, str):
                module_name, _, attr = self.target.partition(":")
                try:
                    obj: Any = importlib.import_module(module_name)
                    for part in attr.split("."):
                        obj = getattr(obj, part)
                except Exception as exc:  # report, do not crash the CLI
                    self.status = f"error: {type(exc).__name__}: {exc}"
                    raise PluginError(
                        f"{self.kind} {self.name!r} from {self.provider} failed to load: "
                        f"{type(exc).__name__}: {exc}"
                    ) from exc
                self._loaded = obj
            else:
                self._loaded = self.target
        return self._loaded

    def as_dict(self) -> dict[str, Any]:
        target = self.target if isinstance(self.target, str) else _qualname(self.target)
        return {
            "kind": self.kind,
            "name": self.name,
            "provider": self.provider,
            "plugin": self.plugin,
            "target": target,
            "status": self.status,
            **({"domain": self.meta["domain"]} if "domain" in self.meta else {}),
        }


@dataclass
class PluginFailure:
    plugin: str
    provider: str
    cause: str

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": "plugin",
            "name": self.plugin,
            "provider": self.provider,
            "plugin": self.plugin,
            "target": "",
            "status": f"error: {self.cause}",
        }


def _qualname(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}:{getattr(obj, '__qualname__', repr(obj))}"


def get_plugin_manager() -> pluggy.PluginManager:
    """A fresh manager with regime's hookspecs and nothing registered."""
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    return pm


class Registry:
    """Every component by kind and name, with where it came from."""

    def __init__(self) -> None:
        self.components: list[Component] = []
        self.failures: list[PluginFailure] = []
        self._index: dict[tuple[str, str], Component] = {}

    def key(self, kind: str, name: str, domain: str | None = None) -> tuple[str, str]:
        return (kind, f"{domain}/{name}" if kind == "partner" else name)

    def add(self, component: Component) -> None:
        key = self.key(component.kind, component.name, component.meta.get("domain"))
        existing = self._index.get(key)
        self.components.append(component)
        if existing is not None:
            message = (
                f"error: duplicate {component.kind} name {key[1]!r} provided by both "
                f"{existing.provider} ({existing.plugin}) and {component.provider} "
                f"({component.plugin})"
            )
            existing.status = component.status = message
            return
        self._index[key] = component

    def component(self, kind: str, name: str, domain: str | None = None) -> Component:
        key = self.key(kind, name, domain)
        if key not in self._index:
            known = ", ".join(sorted(self.names(kind, domain))) or "none"
            raise PluginError(f"unknown {kind} {key[1]!r}; known: {known}")
        return self._index[key]

    def get(self, kind: str, name: str, domain: str | None = None) -> Any:
        return self.component(kind, name, domain).load()

    def names(self, kind: str, domain: str | None = None) -> list[str]:
        out = []
        for (k, n), comp in self._index.items():
            if k != kind:
                continue
            if kind == "partner":
                if domain is not None and comp.meta.get("domain") != domain:
                    continue
                n = comp.name
            out.append(n)
        return out

    def of_kind(self, kind: str) -> list[Component]:
        return [c for c in self.components if c.kind == kind]

    def problems(self) -> list[str]:
        """One line per broken plugin or duplicate name."""
        lines = [f"plugin {f.plugin} ({f.provider}): {f.cause}" for f in self.failures]
        lines += [
            f"{c.kind} {c.name}: {c.status}"
            for c in self.components
            if c.status.startswith("error")
        ]
        return lines

    def rows(self) -> list[dict[str, Any]]:
        rows = [c.as_dict() for c in self.components] + [f.as_dict() for f in self.failures]
        order = list(KINDS) + ["plugin"]
        return sorted(rows, key=lambda r: (order.index(r["kind"]), r["name"], r["provider"]))


def _provider_of(ep: md.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    return dist.name if dist is not None else "?"


def _short_cause(exc: BaseException) -> str:
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if not f.filename.startswith("<")]
    where = f" ({frames[-1].filename}:{frames[-1].lineno})" if frames else ""
    return f"{type(exc).__name__}: {exc}{where}"


def load_registry(
    pm: pluggy.PluginManager | None = None,
    entry_points: Iterable[md.EntryPoint] | None = None,
    extra_plugins: Iterable[tuple[str, Any]] = (),
) -> Registry:
    """Discover plugins and collect their components.

    `entry_points` defaults to the installed `regime` group; `extra_plugins` (name, module)
    lets tests register a plugin object directly, through the same hook calls.
    """
    pm = pm or get_plugin_manager()
    registry = Registry()
    providers: dict[str, str] = {}
    eps = entry_points if entry_points is not None else md.entry_points(group=ENTRY_POINT_GROUP)
    seen: dict[str, str] = {}
    for ep in sorted(eps, key=lambda e: e.name):
        provider = _provider_of(ep)
        if ep.name in seen and seen[ep.name] != provider:
            registry.failures.append(
                PluginFailure(
                    ep.name,
                    provider,
                    f"entry point name {ep.name!r} is also used by {seen[ep.name]}",
                )
            )
            continue
        seen[ep.name] = provider
        try:
            plugin = ep.load()
            pm.register(plugin, name=ep.name)
        except Exception as exc:
            registry.failures.append(PluginFailure(ep.name, provider, _short_cause(exc)))
            continue
        providers[ep.name] = provider
    for name, plugin in extra_plugins:
        pm.register(plugin, name=name)
        providers[name] = getattr(plugin, "__name__", name)
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        registry.failures.append(PluginFailure(str(exc.plugin), "?", str(exc)))

    for kind, hook_name in KINDS.items():
        hook = getattr(pm.hook, hook_name)
        for impl in reversed(hook.get_hookimpls()):  # registration order
            plugin_name = pm.get_name(impl.plugin) or "?"
            provider = providers.get(plugin_name, "?")

            def register(name: str, target: Any, _kind=kind, _pn=plugin_name, _pv=provider, **meta):
                registry.add(Component(_kind, name, target, _pv, _pn, dict(meta)))

            try:
                impl.function(**{arg: register for arg in impl.argnames})
            except Exception as exc:
                registry.failures.append(PluginFailure(plugin_name, provider, _short_cause(exc)))
    return registry
