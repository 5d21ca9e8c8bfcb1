"""Expansion of a valid matrix into cells: one per (domain, detector, seed), each with its
fully resolved spec and the content hash that identifies its results (configs and the code
identities of every component it runs), and the episode count a matrix implies.

Separate so that what fixes a cell's identity (tests/test_identity.py) reads in one place.
"""

from __future__ import annotations

import hashlib
import importlib.metadata as md
import json
from dataclasses import dataclass
from itertools import permutations
from typing import Any

from regime.core.matrix.schema import DetectorEntry, DomainEntry, Matrix, PluginRef
from regime.core.registry import Registry
from regime.core.versions import pipeline


@dataclass(frozen=True)
class Cell:
    """One (domain, detector, seed) combination, fully resolved."""

    hash: str
    episode_key: str  # shared by every detector facing the same episodes (paired comparison)
    matrix: str
    domain: str
    domain_label: str
    detector: str
    detector_label: str
    seed: int
    episodes: int
    spec: dict[str, Any]  # everything that defines the results, as stored JSON
    config: str  # configuration tag: the same for every seed of one configuration
    openloop: int = 0  # open-loop scoring episodes of its (domain, seed) to score


def content_hash(obj: Any, length: int = 16) -> str:
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:length]


def config_tag(spec: dict[str, Any]) -> str:
    """A short tag of a cell's configuration: its spec without the seed, so every seed of
    one configuration shares it and any other difference (params, code versions) changes it."""
    return content_hash({k: v for k, v in spec.items() if k != "seed"}, length=7)


def distribution_version(dist: str) -> str | None:
    try:
        return md.version(dist)
    except (md.PackageNotFoundError, ValueError):
        return None


class _Identities:
    """What identifies a component's code: its class's `code_version` and the name and
    version of the distribution that provides it (memoised for one expansion)."""

    def __init__(self, registry: Registry) -> None:
        self.registry = registry
        self.versions: dict[str, str | None] = {}

    def __call__(self, kind: str, name: str, domain: str | None = None) -> dict[str, Any]:
        component = self.registry.component(kind, name, domain)
        cls = component.load()
        dist = component.provider
        if dist not in self.versions:
            self.versions[dist] = distribution_version(dist)
        return {"code_version": int(getattr(cls, "code_version", 1)), "dist": dist,
                "version": self.versions[dist]}

    def domain(self, domain: dict[str, Any]) -> dict[str, Any]:
        """The code that plays a resolved domain's episodes: environment and partners."""
        return {
            "environment": self("domain", domain["name"]),
            "partners": {p: self("partner", p, domain["name"]) for p in domain["partners"]},
        }

    def metrics(self, domain: dict[str, Any]) -> dict[str, Any]:
        """The metrics the runner computes for a domain's episodes, by name."""
        out = {}
        for name in sorted(self.registry.names("metric")):
            applies = self.registry.get("metric", name).domains
            if applies is None or domain["name"] in applies:
                out[name] = self("metric", name)
        return out


def domain_code(registry: Registry, domain: dict[str, Any]) -> dict[str, Any]:
    """The code identity of what plays a resolved domain's episodes (environment and each
    partner type), as a cell's spec names it under "code"."""
    return _Identities(registry).domain(domain)


def resolve_domain(matrix: Matrix, entry: DomainEntry, registry: Registry) -> dict[str, Any]:
    """The domain part of a cell: everything that fixes which episodes are played."""
    cls = registry.get("domain", entry.name)
    partners = entry.partners or sorted(registry.names("partner", domain=entry.name))
    if entry.transitions == "all":
        transitions = [list(p) for p in permutations(partners, 2)]
    else:
        transitions = [list(p) for p in entry.transitions]
    return {
        "name": entry.name,
        "label": entry.key,
        "horizon": entry.horizon or matrix.horizon,
        "switch_window": list(entry.switch_window or matrix.switch_window),
        "partners": list(partners),
        "transitions": transitions,
        "protocol": entry.protocol,
        "options": cls.Config.model_validate(entry.options).model_dump(mode="json"),
    }


def chosen(matrix: Matrix, kind: str, registry: Registry) -> PluginRef:
    """The matrix's `adapter` or `backbone`; when it names none, the one a plugin registers
    as that kind's default (`regime plugins` marks it), so core names no component."""
    ref = getattr(matrix, kind)
    return ref if ref is not None else PluginRef(name=registry.default(kind))


def expand(matrix: Matrix, registry: Registry) -> list[Cell]:
    """Cells in a stable order: domain x detector x seed.

    A cell's hash covers everything that determines its results: every resolved config and,
    under "code", regime's pipeline versions (core/versions.py) and, for each component it
    runs (environment, partners, detector, adapter, backbone, metrics), the class's
    `code_version` and its distribution's name and version. Any change gives new cells.
    """
    specs = _Specs(matrix, registry)
    evaluated = {d.key for d in matrix.domains if d.evaluate}
    cells = []
    for dkey in specs.domains:
        if dkey not in evaluated:
            continue
        for det in matrix.detectors:
            spec = specs.spec(dkey, det)
            cells += [_cell(matrix, dkey, det, {**spec, "seed": seed}) for seed in matrix.seeds]
    return cells


class _Specs:
    """The spec of each (domain, detector) pair of one matrix, its seed left out: every
    resolved config and, under "code", the identity of each component it runs."""

    def __init__(self, matrix: Matrix, registry: Registry) -> None:
        self.matrix, self.registry = matrix, registry
        self.identity = _Identities(registry)
        self.domains = {d.key: resolve_domain(matrix, d, registry) for d in matrix.domains}
        self.entries = {d.key: d for d in matrix.domains}
        self.default_adapter, self.backbone = (chosen(matrix, f, registry)
                                               for f in ("adapter", "backbone"))

    def spec(self, dkey: str, det: DetectorEntry) -> dict[str, Any]:
        matrix, registry, identity = self.matrix, self.registry, self.identity
        domain = self.domains[dkey]
        cls = registry.get("detector", det.name)
        adapter_ref = det.adapter or self.entries[dkey].adapter or self.default_adapter
        adapter_cls = registry.get("adapter", adapter_ref.name)
        detector = {
            "name": det.name,
            "label": det.key,
            "params": cls.Config.model_validate(det.params).model_dump(mode="json"),
        }
        spec: dict[str, Any] = {
            "domain": domain,
            "detector": detector,
            "adapter": {
                "name": adapter_ref.name,
                "params": adapter_cls.Config.model_validate(adapter_ref.params).model_dump(
                    mode="json"
                ),
            },
        }
        learned = bool(getattr(cls, "learned", False))
        fits = learned or bool(getattr(cls, "calibrated", True))
        code: dict[str, Any] = {
            "pipeline": pipeline(dataset=fits, training=learned),
            "domain": identity.domain(domain),
            "detector": identity("detector", det.name),
            "adapter": identity("adapter", adapter_ref.name),
            "metrics": identity.metrics(domain),
        }
        if fits:
            spec["calibration"] = matrix.calibration.model_dump(mode="json")
            spec["training"] = {
                **matrix.training.model_dump(mode="json"),
                "domain": self.domains[det.train_on or dkey],
            }
            if det.train_on and det.train_on != dkey:
                code["train_domain"] = identity.domain(self.domains[det.train_on])
        if learned:
            backbone = self.backbone
            bcls = registry.get("backbone", backbone.name)
            spec["backbone"] = {
                "name": backbone.name,
                "params": bcls.Config.model_validate(backbone.params).model_dump(mode="json"),
            }
            code["backbone"] = identity("backbone", backbone.name)
        spec["code"] = code
        return spec


def _cell(matrix: Matrix, dkey: str, det: DetectorEntry, spec: dict[str, Any]) -> Cell:
    """The cell of one seed's `spec`."""
    domain, seed = spec["domain"], spec["seed"]
    return Cell(
        hash=content_hash(spec),
        episode_key=content_hash({"domain": domain, "seed": seed}),
        matrix=matrix.name,
        domain=domain["name"],
        domain_label=dkey,
        detector=det.name,
        detector_label=det.key,
        seed=seed,
        episodes=matrix.episodes_per_seed,
        spec=spec,
        config=config_tag(spec),
        openloop=matrix.openloop.episodes,
    )


def episode_count(matrix: Matrix, registry: Registry) -> tuple[int, int]:
    """Test episodes, and open-loop episodes generated for fitting, calibration and
    open-loop scoring."""
    evaluated = [d for d in matrix.domains if d.evaluate]
    seeds = len(matrix.seeds)
    test = len(evaluated) * len(matrix.detectors) * seeds * matrix.episodes_per_seed
    sets: set[tuple[str, str]] = set()  # (training domain, evaluation domain) pairs
    for det in matrix.detectors:
        cls = registry.get("detector", det.name)
        if getattr(cls, "learned", False) or getattr(cls, "calibrated", True):
            for domain in evaluated:
                sets.add((det.train_on or domain.key, domain.key))
    training = matrix.training
    trained_on = {source for source, _ in sets}
    cross = {target for source, target in sets if source != target}
    per_seed = (len(trained_on) * (training.train_episodes + training.val_episodes)
                + len(cross) * training.train_episodes
                + len(evaluated) * matrix.openloop.episodes)
    return test, per_seed * seeds
