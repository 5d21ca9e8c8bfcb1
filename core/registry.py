"""Plugin discovery: one plugin manager, entry points loaded one by one, each guarded.

Built-in plugins are entry points of the `regime` distribution and come through exactly the
same path as a third party's. A plugin that fails to import, or whose hook raises, is
recorded with its distribution, version and cause; the rest keep working. Two components of
one kind with one name are an error naming both providers. A component is registered as a
class or a lazy "module:Class" string; either way it must be of its kind (a detector is a
Detector subclass, a matrix set a list of matrix files) and carry the name it is registered
under: class targets are checked at registration, lazy ones when first loaded, and a failed
check is the component's status.
A component that needs an optional extra of its distribution (`register(..., extra="x")`)
is `unavailable` until that extra is installed, with the pip command in its status.
"""

from __future__ import annotations

import importlib
import importlib.metadata as md
import importlib.util
import inspect
import os
import traceback
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import pluggy
from packaging.requirements import InvalidRequirement, Requirement

from regime.core import hookspecs, interfaces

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
    "command": "regime_register_commands",
    "matrix-set": "regime_register_matrices",
}


# kind -> the base class its components subclass (tables, plots and commands are callables;
# a matrix set is a list of matrix files: PATH_LISTS)
BASES: dict[str, type] = {
    "domain": interfaces.Environment,
    "partner": interfaces.PartnerPolicy,
    "detector": interfaces.Detector,
    "adapter": interfaces.Adapter,
    "backbone": interfaces.Backbone,
    "metric": interfaces.Metric,
}

PATH_LISTS = {"matrix-set"}


class PluginError(Exception):
    """A plugin problem a user can act on (unknown name, duplicate, failed import)."""


def check_target(kind: str, name: str, obj: Any, domain: str | None = None) -> str | None:
    """Why `obj` cannot be the `kind` component `name` (None when it can)."""
    if kind in PATH_LISTS:
        return _not_paths(kind, obj)
    base = BASES.get(kind)
    if base is None:
        return None if callable(obj) else f"{_qualname(obj)} is not callable (a {kind} is)"
    if not (inspect.isclass(obj) and issubclass(obj, base)):
        return f"{_qualname(obj)} is not a {base.__name__} subclass (registered as a {kind})"
    declared = getattr(obj, "name", None)
    if declared != name:
        shown = "no name" if declared is None else f"name = {declared!r}"
        return f"registered as {name!r} but {_qualname(obj)} has {shown}"
    if kind == "partner" and getattr(obj, "domain", None) != domain:
        return (f"registered for domain {domain!r} but {_qualname(obj)} has domain = "
                f"{getattr(obj, 'domain', None)!r}")
    return None


def _not_paths(kind: str, obj: Any) -> str | None:
    """Why `obj` is not a non-empty list of file paths (None when it is)."""
    if isinstance(obj, list | tuple) and obj and all(isinstance(p, str | os.PathLike)
                                                     for p in obj):
        return None
    return f"expected a non-empty list of matrix file paths (a {kind}); got {obj!r}"


def _describe(target: Any) -> str:
    """A target as `regime plugins --json` shows it: a lazy string as is, a list of paths
    joined, a class or function by its qualified name."""
    if isinstance(target, str):
        return target
    if isinstance(target, list | tuple):
        return ", ".join(str(p) for p in target)
    return _qualname(target)


@dataclass
class Component:
    kind: str
    name: str
    target: Any  # a class/callable, or "module:attr"
    provider: str  # distribution name (or "<module>" for plugins registered by hand)
    plugin: str  # entry-point / plugin name
    meta: dict[str, Any] = field(default_factory=dict)
    status: str = "ok"  # "ok", "unavailable: ..." (an extra is missing) or "error: ..."
    version: str = ""  # the provider's version
    _loaded: Any = None

    @property
    def source(self) -> str:
        return f"{self.provider} {self.version}".strip()

    def load(self) -> Any:
        """The component itself, importing and checking a lazy target on first use."""
        if self.status != "ok":
            raise PluginError(f"{self.kind} {self.name!r} from {self.source}: {self.status}")
        if self._loaded is None:
            obj: Any = self.target
            if isinstance(self.target, str):
                module_name, _, attr = self.target.partition(":")
                try:
                    obj = importlib.import_module(module_name)
                    for part in attr.split("."):
                        obj = getattr(obj, part)
                except (Exception, SystemExit) as exc:  # report, do not end the CLI
                    self.status = f"error: {type(exc).__name__}: {exc}"
                    raise PluginError(
                        f"{self.kind} {self.name!r} from {self.source} failed to load: "
                        f"{type(exc).__name__}: {exc}"
                    ) from exc
                problem = check_target(self.kind, self.name, obj, self.meta.get("domain"))
                if problem:
                    self.status = f"error: {problem}"
                    raise PluginError(f"{self.kind} {self.name!r} from {self.source}: {problem}")
            self._loaded = obj
        return self._loaded

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "name": self.name,
            "provider": self.provider,
            "version": self.version,
            "plugin": self.plugin,
            "target": _describe(self.target),
            "status": self.status,
            **({"domain": self.meta["domain"]} if "domain" in self.meta else {}),
            **({"default": True} if self.meta.get("default") else {}),
        }


@dataclass
class PluginFailure:
    plugin: str
    provider: str
    cause: str
    stage: str = "import"  # what failed: "import", or "register" (a hook raised)
    version: str = ""

    def describe(self) -> str:
        source = f"{self.provider} {self.version}".strip()
        return f"plugin {self.plugin!r} ({source}) failed to {self.stage}: {self.cause}"

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": "plugin",
            "name": self.plugin,
            "provider": self.provider,
            "version": self.version,
            "plugin": self.plugin,
            "target": "",
            "status": f"error: failed to {self.stage}: {self.cause}",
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
            if self.failures:  # the name may belong to a plugin that never registered
                causes = "; ".join(f.describe() for f in self.failures)
                raise PluginError(f"unknown {kind} {key[1]!r}: {causes} (known: {known})")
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

    def default(self, kind: str) -> str:
        """The one component of `kind` a plugin registered with `default=True`: what a
        matrix or command that names none uses, so core names no domain or method."""
        marked = self._defaults(kind)
        if len(marked) != 1:
            raise PluginError(self._no_default(kind, marked))
        return marked[0].name

    def _defaults(self, kind: str) -> list[Component]:
        return [c for c in self._index.values() if c.kind == kind and c.meta.get("default")]

    def _no_default(self, kind: str, marked: list[Component]) -> str:
        if not marked:
            return (f"no default {kind} is registered (known: "
                    f"{', '.join(sorted(self.names(kind))) or 'none'})")
        return (f"{len(marked)} plugins register a default {kind}: "
                + ", ".join(sorted(f"{c.name} ({c.provider})" for c in marked)))

    def with_role(self, role: str) -> list[str]:
        """Detectors whose class declares `role` ("oracle", "no-detection"): the controls,
        chosen by what they declare, never by name (loads each detector; broken ones are
        skipped, `problems` reports them)."""
        out = []
        for name in self.names("detector"):
            try:
                if self.get("detector", name).role == role:
                    out.append(name)
            except PluginError:
                continue
        return out

    def check_all(self) -> None:
        """Import and check every usable component now, so a lazy target that is not what
        it was registered as shows in its status (as `load` would on first use)."""
        for component in self.components:
            if component.status == "ok":
                try:
                    component.load()
                except PluginError:
                    pass  # recorded in the component's status

    def problems(self) -> list[str]:
        """One line per broken plugin, broken component or duplicate name (a component
        waiting for an extra that is not installed is not a problem)."""
        lines = [f.describe() for f in self.failures]
        lines += [
            f"{c.kind} {c.name} ({c.source}): {c.status}"
            for c in self.components
            if c.status.startswith("error")
        ]
        lines += [self._no_default(kind, marked) for kind in KINDS
                  if len(marked := self._defaults(kind)) > 1]
        return lines

    def rows(self) -> list[dict[str, Any]]:
        rows = [c.as_dict() for c in self.components] + [f.as_dict() for f in self.failures]
        order = list(KINDS) + ["plugin"]
        return sorted(rows, key=lambda r: (order.index(r["kind"]), r["name"], r["provider"]))


def _provider_of(ep: md.EntryPoint) -> tuple[str, str]:
    """The distribution behind an entry point: (name, version)."""
    dist = getattr(ep, "dist", None)
    return (dist.name, dist.version) if dist is not None else ("?", "")


def _importable(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def _installed(requirement: Requirement) -> bool:
    """The distribution is installed and its top-level modules can be found (not imported)."""
    try:
        dist = md.distribution(requirement.name)
    except md.PackageNotFoundError:
        return False
    top = (dist.read_text("top_level.txt") or "").split()
    return all(_importable(m) for m in top or [requirement.name.replace("-", "_")])


def missing_for_extra(provider: str, extra: str) -> list[str]:
    """The requirements of `provider[extra]` that are not installed (names, as declared)."""
    try:
        declared = md.distribution(provider).requires or []
    except md.PackageNotFoundError:
        return []
    missing = []
    for line in declared:
        try:
            req = Requirement(line)
        except InvalidRequirement:
            continue
        if req.marker is None or not req.marker.evaluate({"extra": extra}):
            continue
        if req.name == provider:  # an extra made of other extras
            missing += [m for sub in sorted(req.extras) for m in missing_for_extra(provider, sub)]
        elif not _installed(req):
            missing.append(req.name)
    return list(dict.fromkeys(missing))


def _availability(provider: str, extra: str | None, cache: dict[str, str]) -> str:
    """ "ok", or "unavailable: ..." naming the extra to install."""
    if extra is None:
        return "ok"
    if extra not in cache:
        missing = missing_for_extra(provider, extra)
        cache[extra] = "ok" if not missing else (
            f"unavailable: needs the {provider}[{extra}] extra "
            f"(pip install '{provider}[{extra}]'); not installed: {', '.join(missing)}"
        )
    return cache[extra]


def _short_cause(exc: BaseException) -> str:
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if not f.filename.startswith("<")]
    where = f" ({frames[-1].filename}:{frames[-1].lineno})" if frames else ""
    return f"{type(exc).__name__}: {exc}{where}"


def _names_from_env(variable: str) -> set[str] | None:
    value = os.environ.get(variable)
    return None if value is None else {n.strip() for n in value.split(",") if n.strip()}


def _selected(eps: Iterable[md.EntryPoint]) -> list[md.EntryPoint]:
    """The installed plugins this process loads: $REGIME_LOAD_PLUGINS (comma-separated
    entry-point names; empty: none) keeps only those, $REGIME_DISABLE_PLUGINS drops those,
    as llm and datasette do, e.g. to rule a broken or slow plugin out of a run. Pool
    workers inherit the environment, so they load the same set."""
    keep = _names_from_env("REGIME_LOAD_PLUGINS")
    drop = _names_from_env("REGIME_DISABLE_PLUGINS") or set()
    return [ep for ep in eps if (keep is None or ep.name in keep) and ep.name not in drop]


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
    eps = entry_points if entry_points is not None else _selected(
        md.entry_points(group=ENTRY_POINT_GROUP))
    providers = _register_entry_points(pm, eps, registry.failures)
    for name, plugin in extra_plugins:
        pm.register(plugin, name=name)
        providers[name] = (getattr(plugin, "__name__", name), "")
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        registry.failures.append(PluginFailure(str(exc.plugin), "?", str(exc), "register"))
    _collect_components(pm, providers, registry)
    return registry


def _register_entry_points(
    pm: pluggy.PluginManager, eps: Iterable[md.EntryPoint], failures: list[PluginFailure]
) -> dict[str, tuple[str, str]]:
    """Load and register each entry point on its own, so one broken plugin (or a second
    distribution reusing an entry-point name) is a reported failure, not a dead CLI.
    Returns the provider (distribution, version) of each registered plugin name."""
    providers: dict[str, tuple[str, str]] = {}
    seen: dict[str, str] = {}
    for ep in sorted(eps, key=lambda e: e.name):
        provider, version = _provider_of(ep)
        if ep.name in seen and seen[ep.name] != provider:
            failures.append(
                PluginFailure(
                    ep.name,
                    provider,
                    f"entry point name {ep.name!r} is also used by {seen[ep.name]}",
                    version=version,
                )
            )
            continue
        seen[ep.name] = provider
        try:
            plugin = ep.load()
            pm.register(plugin, name=ep.name)
        except (Exception, SystemExit) as exc:  # a plugin that exits ends only itself
            failures.append(PluginFailure(ep.name, provider, _short_cause(exc), version=version))
            continue
        providers[ep.name] = (provider, version)
    return providers


def _collect_components(
    pm: pluggy.PluginManager, providers: dict[str, tuple[str, str]], registry: Registry
) -> None:
    """Call every registration hook of every kind, in registration order."""
    extras: dict[str, dict[str, str]] = {}  # provider -> extra -> availability
    for kind, hook_name in KINDS.items():
        hook = getattr(pm.hook, hook_name)
        for impl in reversed(hook.get_hookimpls()):  # registration order
            _call_registration(pm, impl, kind, providers, extras, registry)


def _call_registration(
    pm: pluggy.PluginManager,
    impl: pluggy.HookImpl,
    kind: str,
    providers: dict[str, tuple[str, str]],
    extras: dict[str, dict[str, str]],
    registry: Registry,
) -> None:
    """Run one plugin's hook with a `register` callback. Its components are added only once
    the whole hook succeeds, so nothing half-registered stays usable."""
    plugin_name = pm.get_name(impl.plugin) or "?"
    provider, version = providers.get(plugin_name, ("?", ""))
    made: list[Component] = []

    def register(name: Any, target: Any = None, **meta: Any) -> None:
        made.append(_component(kind, name, target, provider, version, plugin_name, meta,
                               extras.setdefault(provider, {})))

    try:
        impl.function(**{arg: register for arg in impl.argnames})
    except (Exception, SystemExit) as exc:
        registry.failures.append(
            PluginFailure(plugin_name, provider, _short_cause(exc), "register", version)
        )
        return
    for component in made:
        registry.add(component)


def _component(kind: str, name: Any, target: Any, provider: str, version: str, plugin: str,
               meta: dict[str, Any], extras: dict[str, str]) -> Component:
    """What one `register(...)` call adds: `register(Class)` takes the name (and a partner's
    domain) from the class; a class target is checked now, a lazy one when loaded."""
    meta = dict(meta)
    extra = meta.pop("extra", None)
    if target is None:
        target = name
        name = getattr(target, "name", None)
        if kind not in BASES:  # a table, plot or command function is named by its own name
            name = name or getattr(target, "__name__", None)
        if kind == "partner":
            meta.setdefault("domain", getattr(target, "domain", None))
    if not isinstance(name, str):
        name = _qualname(target)
        status = f"error: register({name}) without a name: the class has no `name`"
    else:
        status = _availability(provider, extra, extras)
        if not isinstance(target, str) and status == "ok":
            problem = check_target(kind, name, target, meta.get("domain"))
            status = f"error: {problem}" if problem else "ok"
    return Component(kind, name, target, provider, plugin, meta, status, version)
