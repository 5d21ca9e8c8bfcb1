"""Experiment matrices: YAML in, validated specs and content-hashed cells out.

A matrix is validated whole (core fields, then every plugin's own options) before anything
runs; each problem becomes one line naming the file, the YAML line, the dotted field path and
what was expected.
"""

from __future__ import annotations

import hashlib
import importlib.metadata as md
import inspect
import json
from dataclasses import dataclass
from itertools import permutations
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from regime.core.registry import PluginError, Registry
from regime.core.versions import pipeline


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PluginRef(Strict):
    name: str
    params: dict[str, Any] = Field(default_factory=dict)


class DomainEntry(Strict):
    name: str
    label: str | None = None
    horizon: int | None = Field(default=None, ge=2)
    switch_window: tuple[int, int] | None = None
    partners: list[str] | None = None  # default: every partner type the domain registers
    transitions: Literal["all"] | list[tuple[str, str]] = "all"
    protocol: str = "single-switch"
    options: dict[str, Any] = Field(default_factory=dict)
    evaluate: bool = True  # False: only a training source for detectors' `train_on`
    adapter: PluginRef | None = None  # this domain's cells (a detector entry's adapter wins)

    @property
    def key(self) -> str:
        return self.label or self.name


class DetectorEntry(Strict):
    name: str
    label: str | None = None
    params: dict[str, Any] = Field(default_factory=dict)
    train_on: str | None = None  # label of another domain entry (cross-domain evaluation)
    adapter: PluginRef | None = None

    @property
    def key(self) -> str:
        return self.label or self.name


class Training(Strict):
    """Shared by every learned detector (paper Sec. "Training objective")."""

    train_episodes: int = Field(default=240, ge=1)
    val_episodes: int = Field(default=48, ge=1)
    epochs: int = Field(default=50, ge=1)  # paper: 50 epochs
    batch_size: int = Field(default=64, ge=1)  # paper: batch 64
    lr: float = Field(default=1e-3, gt=0)  # paper: Adam lr 1e-3
    weight_decay: float = Field(default=1e-4, ge=0)  # paper: weight decay 1e-4
    lambda_type: float = Field(default=1.0, ge=0)  # paper: lambda_theta = 1
    lambda_switch: float = Field(default=2.0, ge=0)  # paper: lambda_s = 2
    window: int = Field(default=50, ge=2)  # paper Table "Inference": T = 50 window


class Calibration(Strict):
    """How a detector's alarm threshold is chosen on validation episodes (docs/metrics.md)."""

    tolerance: int = Field(default=3, ge=0)
    criterion: Literal["f1"] = "f1"


class Traces(Strict):
    episodes: int = Field(default=4, ge=0)  # first N episodes of every cell keep step traces
    # of those, the first M also keep the detector's embedding (the bulk of a trace);
    # None: all of them
    embeddings: int | None = Field(default=None, ge=0)


class Output(Strict):
    """A table or figure this matrix feeds: `regime reproduce` builds it from this matrix's
    cells alone, at each tolerance, passing `params` to the builder (e.g. the ablation's
    `reference`). Written as a bare name or as a mapping."""

    name: str
    tolerances: list[int] | None = None  # None: the matrix's first tolerance
    params: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="before")
    @classmethod
    def _from_name(cls, value: Any) -> Any:
        return {"name": value} if isinstance(value, str) else value


class Matrix(Strict):
    name: str
    description: str = ""
    db: str = "results.db"
    seeds: list[int] = Field(min_length=1)
    episodes_per_seed: int = Field(ge=1)
    horizon: int = Field(default=200, ge=2)  # paper Sec. "Experimental Setup": 200 steps
    switch_window: tuple[int, int] = (30, 100)  # paper: t_s ~ U[30, 100]
    domains: list[DomainEntry] = Field(min_length=1)
    detectors: list[DetectorEntry] = Field(min_length=1)
    adapter: PluginRef = PluginRef(name="belief")
    backbone: PluginRef = PluginRef(name="state-mlp")
    training: Training = Training()
    calibration: Calibration = Calibration()
    traces: Traces = Traces()
    tolerances: list[int] = Field(default_factory=lambda: [3, 5])
    tables: list[Output] = Field(default_factory=list)  # what `regime reproduce` builds
    figures: list[Output] = Field(default_factory=list)

    @model_validator(mode="after")
    def _unique_labels(self) -> Matrix:
        if not any(d.evaluate for d in self.domains):
            raise ValueError("domains: at least one domain must have evaluate: true")
        for field_name, entries in (("domains", self.domains), ("detectors", self.detectors)):
            seen: set[str] = set()
            for entry in entries:
                if entry.key in seen:
                    raise ValueError(f"{field_name}: label {entry.key!r} is used twice")
                seen.add(entry.key)
        return self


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


class MatrixError(Exception):
    """One or more problems in a matrix file; `problems` is one line each."""

    def __init__(self, problems: list[str]):
        super().__init__("\n".join(problems))
        self.problems = problems


# ----------------------------------------------------------------------------- loading


def _line_of(node: yaml.Node | None, loc: tuple[Any, ...]) -> int | None:
    """1-based line of the YAML node at `loc`, or of its nearest existing parent."""
    line = node.start_mark.line + 1 if node is not None else None
    for part in loc:
        if isinstance(node, yaml.MappingNode):
            nxt = next((v for k, v in node.value if k.value == part), None)
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int):
            nxt = node.value[part] if part < len(node.value) else None
        else:
            nxt = None
        if nxt is None:
            break
        node = nxt
        line = node.start_mark.line + 1
    return line


def format_loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def _describe(err: dict[str, Any]) -> str:
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        return "unknown field (not allowed here)"
    if err["type"] == "missing":
        return "required field is missing"
    if "input" in err and err["type"] not in ("missing",):
        shown = repr(err["input"])
        if len(shown) > 60:
            shown = shown[:57] + "..."
        return f"{msg}; got {shown}"
    return msg


def _problems(path: Path, root: yaml.Node | None, exc: ValidationError, prefix=()) -> list[str]:
    lines = []
    for err in exc.errors():
        loc = tuple(prefix) + tuple(p for p in err["loc"] if not str(p).startswith("function-"))
        # pydantic reports union branches (e.g. transitions: 'all' | list) as loc parts
        loc = tuple(p for p in loc if p not in ("literal['all']", "list[tuple[str,str]]"))
        line = _line_of(root, loc)
        where = f"{path}:{line}" if line else str(path)
        lines.append(f"{where}: {format_loc(loc)}: {_describe(err)}")
    return list(dict.fromkeys(lines))


def read_yaml(path: Path) -> tuple[Any, yaml.Node | None]:
    """Parse with the safe loader only; also return the node tree for line numbers."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise MatrixError([f"{path}: cannot read: {exc.strerror}"]) from exc
    try:
        data = yaml.safe_load(text)
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark else str(path)
        problem = getattr(exc, "problem", None) or str(exc)
        raise MatrixError([f"{where}: not valid YAML: {problem}"]) from exc
    if not isinstance(data, dict):
        raise MatrixError([f"{path}: expected a mapping of matrix fields at the top level"])
    return data, root


def load_matrix(path: str | Path, registry: Registry) -> Matrix:
    """Read and validate a matrix, including every plugin's options; raise MatrixError."""
    path = Path(path)
    data, root = read_yaml(path)
    try:
        matrix = Matrix.model_validate(data)
    except ValidationError as exc:
        raise MatrixError(_problems(path, root, exc)) from None
    problems = validate_plugins(matrix, registry, path, root)
    if not problems:
        problems = transfer_problems(matrix, registry, path, root)
    if problems:
        raise MatrixError(problems)
    return matrix


def _check_config(cls: Any, params: dict, path, root, loc) -> list[str]:
    try:
        cls.Config.model_validate(params)
    except ValidationError as exc:
        return _problems(path, root, exc, prefix=loc)
    return []


def validate_plugins(matrix: Matrix, registry: Registry, path: Path, root) -> list[str]:
    """Every plugin a matrix names exists, loads, and accepts its options."""
    problems: list[str] = []

    def where(loc: tuple) -> str:
        line = _line_of(root, loc)
        return f"{path}:{line}" if line else str(path)

    def get(kind: str, name: str, loc: tuple, domain: str | None = None):
        try:
            return registry.get(kind, name, domain)
        except PluginError as exc:
            problems.append(f"{where(loc)}: {format_loc(loc)}: {exc}")
            return None

    domain_keys = {d.key for d in matrix.domains}
    for i, entry in enumerate(matrix.domains):
        cls = get("domain", entry.name, ("domains", i, "name"))
        if cls is None:
            continue
        problems += _check_config(cls, entry.options, path, root, ("domains", i, "options"))
        if entry.adapter is not None:
            acls = get("adapter", entry.adapter.name, ("domains", i, "adapter", "name"))
            if acls is not None:
                problems += _check_config(
                    acls, entry.adapter.params, path, root, ("domains", i, "adapter", "params")
                )
        known = registry.names("partner", domain=entry.name)
        for j, partner in enumerate(entry.partners or []):
            if partner not in known:
                loc = ("domains", i, "partners", j)
                problems.append(
                    f"{where(loc)}: {format_loc(loc)}: unknown partner type {partner!r} for "
                    f"domain {entry.name!r}; known: {', '.join(sorted(known)) or 'none'}"
                )
        partners = entry.partners or known
        if entry.transitions != "all":
            for j, pair in enumerate(entry.transitions):
                loc = ("domains", i, "transitions", j)
                bad = [p for p in pair if p not in partners]
                if bad or pair[0] == pair[1]:
                    problems.append(
                        f"{where(loc)}: {format_loc(loc)}: expected two different partner types "
                        f"from {sorted(partners)}; got {list(pair)}"
                    )
        protocols = getattr(cls, "protocols", ("single-switch",))
        if entry.protocol not in protocols:
            loc = ("domains", i, "protocol")
            problems.append(
                f"{where(loc)}: {format_loc(loc)}: expected one of {list(protocols)}; "
                f"got {entry.protocol!r}"
            )
        window = entry.switch_window or matrix.switch_window
        horizon = entry.horizon or matrix.horizon
        if not 0 < window[0] <= window[1] < horizon:
            loc = ("domains", i, "switch_window") if entry.switch_window else ("switch_window",)
            problems.append(
                f"{where(loc)}: {format_loc(loc)}: expected 0 < start <= end < horizon "
                f"({horizon}); got {list(window)}"
            )
    for i, entry in enumerate(matrix.detectors):
        cls = get("detector", entry.name, ("detectors", i, "name"))
        if cls is not None:
            problems += _check_config(cls, entry.params, path, root, ("detectors", i, "params"))
        if entry.train_on is not None and entry.train_on not in domain_keys:
            loc = ("detectors", i, "train_on")
            problems.append(
                f"{where(loc)}: {format_loc(loc)}: expected the label of a domain in this "
                f"matrix ({', '.join(sorted(domain_keys))}); got {entry.train_on!r}"
            )
        if entry.adapter is not None:
            acls = get("adapter", entry.adapter.name, ("detectors", i, "adapter", "name"))
            if acls is not None:
                problems += _check_config(
                    acls, entry.adapter.params, path, root, ("detectors", i, "adapter", "params")
                )
    for field_name in ("adapter", "backbone"):
        ref: PluginRef = getattr(matrix, field_name)
        cls = get(field_name, ref.name, (field_name, "name"))
        if cls is not None:
            problems += _check_config(cls, ref.params, path, root, (field_name, "params"))
    for field_name, kind in (("tables", "table"), ("figures", "plot")):
        for i, output in enumerate(getattr(matrix, field_name)):
            builder = get(kind, output.name, (field_name, i, "name"))
            if builder is None or not output.params:
                continue
            accepted = inspect.signature(builder).parameters
            if any(p.kind is p.VAR_KEYWORD for p in accepted.values()):
                continue
            for key in output.params:
                if key not in accepted:
                    loc = (field_name, i, "params", key)
                    problems.append(f"{where(loc)}: {format_loc(loc)}: {kind} {output.name!r} "
                                    f"takes no option {key!r}")
    return problems


def transfer_problems(matrix: Matrix, registry: Registry, path: Path, root) -> list[str]:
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
                line = _line_of(root, loc)
                where = f"{path}:{line}" if line else str(path)
                problems.append(f"{where}: {format_loc(loc)}: {problem}")
    return problems


# ----------------------------------------------------------------------------- cells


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


def expand(matrix: Matrix, registry: Registry) -> list[Cell]:
    """Cells in a stable order: domain x detector x seed.

    A cell's hash covers everything that determines its results: every resolved config and,
    under "code", regime's pipeline versions (core/versions.py) and, for each component it
    runs (environment, partners, detector, adapter, backbone, metrics), the class's
    `code_version` and its distribution's name and version. Any change gives new cells.
    """
    identity = _Identities(registry)
    domains = {d.key: resolve_domain(matrix, d, registry) for d in matrix.domains}
    entries = {d.key: d for d in matrix.domains}
    cells = []
    evaluated = {d.key for d in matrix.domains if d.evaluate}
    for dkey, domain in domains.items():
        if dkey not in evaluated:
            continue
        for det in matrix.detectors:
            cls = registry.get("detector", det.name)
            adapter_ref = det.adapter or entries[dkey].adapter or matrix.adapter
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
                    "domain": domains[det.train_on or dkey],
                }
                if det.train_on and det.train_on != dkey:
                    code["train_domain"] = identity.domain(domains[det.train_on])
            if learned:
                bcls = registry.get("backbone", matrix.backbone.name)
                spec["backbone"] = {
                    "name": matrix.backbone.name,
                    "params": bcls.Config.model_validate(matrix.backbone.params).model_dump(
                        mode="json"
                    ),
                }
                code["backbone"] = identity("backbone", matrix.backbone.name)
            spec["code"] = code
            for seed in matrix.seeds:
                cell_spec = {**spec, "seed": seed}
                cells.append(
                    Cell(
                        hash=content_hash(cell_spec),
                        episode_key=content_hash({"domain": domain, "seed": seed}),
                        matrix=matrix.name,
                        domain=domain["name"],
                        domain_label=dkey,
                        detector=det.name,
                        detector_label=det.key,
                        seed=seed,
                        episodes=matrix.episodes_per_seed,
                        spec=cell_spec,
                        config=config_tag(cell_spec),
                    )
                )
    return cells
