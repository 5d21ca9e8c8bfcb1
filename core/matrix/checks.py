"""Checks of a schema-valid matrix against the registered plugins: every plugin it names
exists, loads and accepts its options, and the rules that span fields hold (labels,
partners and transitions, schedules within the horizon, adapter mappings, cross-domain
transfer).

Separate from loading.py because they need the registry and build plugin classes, where the
schema and the YAML reading need neither.
"""

from __future__ import annotations

import inspect
from typing import Any

from pydantic import ValidationError

from regime.core.interfaces import Environment, truth_delay_problem
from regime.core.matrix.expansion import chosen, resolve_domain
from regime.core.matrix.problems import Source, format_loc, problem_lines, validated
from regime.core.matrix.schema import DetectorEntry, DomainEntry, Matrix, PluginRef
from regime.core.registry import PluginError, Registry


def _check_config(cls: Any, params: dict, source: Source, loc) -> list[str]:
    try:
        validated(cls.Config, params)
    except ValidationError as exc:
        return problem_lines(source, exc, prefix=loc, data=params)
    return []


def validate_plugins(matrix: Matrix, registry: Registry, source: Source) -> list[str]:
    """Every plugin a matrix names exists, loads and accepts its options, and the rules that
    span fields hold (labels, transitions, schedules within the horizon, adapter mappings)."""
    check = _PluginChecks(matrix, registry, source)
    check.labels()
    for i, entry in enumerate(matrix.domains):
        check.domain(i, entry)
    for i, entry in enumerate(matrix.detectors):
        check.detector(i, entry)
    check.defaults()
    check.domain_adapters()
    check.outputs()
    return list(dict.fromkeys(check.problems))


class _PluginChecks:
    """validate_plugins, one section of the matrix per method, run in the order of the
    matrix's fields; `problems` collects their lines in that order."""

    def __init__(self, matrix: Matrix, registry: Registry, source: Source) -> None:
        self.matrix, self.registry, self.source = matrix, registry, source
        self.problems: list[str] = []
        self.described: dict[int, Any] = {}  # domain entry index -> DomainInfo (None: unknown)

    def report(self, loc: tuple, message: str) -> None:
        self.problems.append(f"{self.source.where(loc)}: {format_loc(loc)}: {message}")

    def get(self, kind: str, name: str, loc: tuple) -> Any:
        try:
            return self.registry.get(kind, name)
        except PluginError as exc:
            self.report(loc, str(exc))
            return None

    def config(self, cls: Any, params: dict, loc: tuple) -> bool:
        """Whether `params` pass the plugin's `Config`; reports each problem if not."""
        found = _check_config(cls, params, self.source, loc)
        self.problems += found
        return not found

    def plugin(self, kind: str, ref: PluginRef, loc: tuple) -> Any:
        """The class `ref` (at `loc`) names if it exists and takes its params, else None."""
        cls = self.get(kind, ref.name, (*loc, "name"))
        if cls is None or not self.config(cls, ref.params, (*loc, "params")):
            return None
        return cls

    def labels(self) -> None:
        """Some domain is evaluated, and labels are distinct within domains and detectors."""
        matrix = self.matrix
        if not any(d.evaluate for d in matrix.domains):
            self.report(("domains",), "at least one domain must have evaluate: true")
        for field_name, entries in (("domains", matrix.domains), ("detectors", matrix.detectors)):
            seen: set[str] = set()
            for i, entry in enumerate(entries):
                if entry.key in seen:
                    field = "label" if entry.label else "name"
                    self.report((field_name, i, field), f"label {entry.key!r} is used twice; "
                                "give each entry a distinct label")
                seen.add(entry.key)

    def domain(self, i: int, entry: DomainEntry) -> None:
        """A domain entry's options, partners, transitions, protocol and schedule."""
        cls = self.get("domain", entry.name, ("domains", i, "name"))
        if cls is None:
            return
        options_valid = self.config(cls, entry.options, ("domains", i, "options"))
        partners = self.partners(i, entry)
        protocols = cls.protocols
        if entry.protocol not in protocols:
            self.report(("domains", i, "protocol"),
                        f"expected one of {list(protocols)}; got {entry.protocol!r}")
        self.schedule(i, entry, cls, partners, options_valid and entry.protocol in protocols)

    def partners(self, i: int, entry: DomainEntry) -> list[str]:
        """A domain entry's partner types and transitions among them; returns its partners."""
        known = self.registry.names("partner", domain=entry.name)
        for j, partner in enumerate(entry.partners or []):
            if partner not in known:
                self.report(("domains", i, "partners", j), f"unknown partner type "
                            f"{partner!r} for domain {entry.name!r}; known: "
                            f"{', '.join(sorted(known)) or 'none'}")
        partners = entry.partners or sorted(known)
        if entry.transitions != "all":
            for j, pair in enumerate(entry.transitions):
                bad = [p for p in pair if p not in partners]
                if bad or pair[0] == pair[1]:
                    self.report(("domains", i, "transitions", j), "expected two different "
                                f"partner types from {sorted(partners)}; got {list(pair)}")
        elif len(partners) < 2:
            loc = ("domains", i, "partners") if entry.partners else ("domains", i, "name")
            self.report(loc, "transitions 'all' needs at least two partner types to switch "
                        f"between; got {list(partners)}")
        return partners

    def schedule(self, i: int, entry: DomainEntry, cls: Any, partners: list[str],
                 usable: bool) -> None:
        """The domain's switch schedule within the horizon; with `usable` options and
        protocol, also records the entry's DomainInfo for the checks that need it."""
        matrix = self.matrix
        window = entry.switch_window or matrix.switch_window
        horizon = entry.horizon or matrix.horizon
        # with unusable options only the rule every domain shares can be checked
        checker = cls if usable else Environment
        config = cls.Config.model_validate(entry.options) if usable else None
        try:
            for loc, message in checker.check_schedule(config, horizon, window, entry.protocol):
                if loc[0] in ("switch_window", "horizon") and getattr(entry, loc[0]) is None:
                    self.report(loc, message)  # the matrix-wide value
                else:
                    self.report(("domains", i, *loc), message)
            if usable:
                self.described[i] = cls.describe(config, tuple(partners))
        except Exception as exc:  # a plugin's own check failing is the plugin's problem
            self.report(("domains", i, "partners") if entry.partners else ("domains", i, "name"),
                        f"{type(exc).__name__}: {exc}" if not isinstance(exc, ValueError)
                        else str(exc))

    def detector(self, i: int, entry: DetectorEntry) -> None:
        """A detector entry's params, truth delay, `train_on` and own adapter."""
        cls = self.get("detector", entry.name, ("detectors", i, "name"))
        if cls is not None and self.config(cls, entry.params, ("detectors", i, "params")) \
                and cls.privileged:
            self.truth_delay(cls, entry.params, ("detectors", i))
        domain_keys = {d.key for d in self.matrix.domains}
        if entry.train_on is not None and entry.train_on not in domain_keys:
            self.report(("detectors", i, "train_on"), "expected the label of a domain in this "
                        f"matrix ({', '.join(sorted(domain_keys))}); got {entry.train_on!r}")
        if entry.adapter is not None:
            acls = self.plugin("adapter", entry.adapter, ("detectors", i, "adapter"))
            if acls is not None:
                self.adapter_fits(acls, entry.adapter.params, self.described,
                                  ("detectors", i, "adapter", "params"))

    def defaults(self) -> None:
        """The matrix-wide adapter and backbone (or the registered defaults); the adapter
        against the domains without an adapter of their own, where a detector uses it."""
        matrix = self.matrix
        for field_name in ("adapter", "backbone"):
            try:
                ref = chosen(matrix, field_name, self.registry)
            except PluginError as exc:
                self.report((field_name,), f"{exc}; expected {field_name}: {{name: NAME}}")
                continue
            cls = self.plugin(field_name, ref, (field_name,))
            used = any(d.adapter is None for d in matrix.detectors)
            if field_name == "adapter" and used and cls is not None:
                plain = {i: v for i, v in self.described.items()
                         if matrix.domains[i].adapter is None}
                self.adapter_fits(cls, ref.params, plain, (field_name, "params"))

    def domain_adapters(self) -> None:
        """A domain's own adapter, in that domain."""
        for i, entry in enumerate(self.matrix.domains):
            if entry.adapter is None:
                continue
            acls = self.plugin("adapter", entry.adapter, ("domains", i, "adapter"))
            if acls is not None and i in self.described:
                self.adapter_fits(acls, entry.adapter.params, {i: self.described[i]},
                                  ("domains", i, "adapter", "params"))

    def outputs(self) -> None:
        """Each table and figure exists and takes the params it is given."""
        for field_name, kind in (("tables", "table"), ("figures", "plot")):
            for i, output in enumerate(getattr(self.matrix, field_name)):
                builder = self.get(kind, output.name, (field_name, i, "name"))
                if builder is None or not output.params:
                    continue
                accepted = inspect.signature(builder).parameters
                if any(p.kind is p.VAR_KEYWORD for p in accepted.values()):
                    continue
                for key in output.params:
                    if key not in accepted:
                        self.report((field_name, i, "params", key),
                                    f"{kind} {output.name!r} takes no option {key!r}")

    def truth_delay(self, cls: Any, params: dict, loc: tuple) -> None:
        """A privileged detector's `truth_delay` as built for each domain (it may derive from
        its params): a negative one would let the control read the partner's future type."""
        config = cls.Config.model_validate(params)
        for info in {id(v): v for v in self.described.values() if v is not None}.values():
            try:
                problem = truth_delay_problem(cls(config, info))
            except Exception as exc:  # a plugin's constructor failing is the plugin's problem
                problem = f"detector could not be built: {type(exc).__name__}: {exc}"
            if problem is not None:
                self.report((*loc, "params"), problem)
                return

    def adapter_fits(self, cls: Any, params: dict, described: dict[int, Any],
                     loc: tuple) -> None:
        """An adapter's options against every domain it acts in (e.g. a strategy mapping
        that names a strategy the domain does not have)."""
        config = cls.Config.model_validate(params)
        for i, info in described.items():
            if info is None or not self.matrix.domains[i].evaluate:
                continue
            try:
                found = cls.check(config, info)
            except Exception as exc:  # a plugin's own check failing is the plugin's problem
                found = [((), f"adapter check failed: {type(exc).__name__}: {exc}")]
            for sub, message in found:
                self.report((*loc, *sub), f"{message} (domain {self.matrix.domains[i].key!r})")


def transfer_problems(matrix: Matrix, registry: Registry, source: Source) -> list[str]:
    """Each cross-domain cell (`train_on` another domain) that its detector refuses
    (`Detector.transfer_problem`, e.g. heads that would be freshly initialised). Builds the
    domains involved for their DomainInfo, so it runs only where `train_on` is used."""
    from regime.core.factory import make_environment

    entries = {d.key: d for d in matrix.domains}
    infos: dict[str, Any] = {}

    def info(key: str):
        if key not in infos:
            env = make_environment(resolve_domain(matrix, entries[key], registry), registry)
            infos[key] = env.info
            env.close()
        return infos[key]

    problems = []
    for i, det in enumerate(matrix.detectors):
        if det.train_on is None:
            continue
        cls = registry.get("detector", det.name)
        config = cls.Config.model_validate(det.params)
        for domain in matrix.domains:
            if not domain.evaluate or domain.key == det.train_on:
                continue
            problem = cls.transfer_problem(config, info(det.train_on), info(domain.key))
            if problem is not None:
                loc = ("detectors", i, "train_on")
                problems.append(f"{source.where(loc)}: {format_loc(loc)}: {problem}")
    return problems

