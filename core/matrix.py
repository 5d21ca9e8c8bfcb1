"""Experiment matrices: YAML in, validated specs and content-hashed cells out.

A matrix is validated whole (core fields, then every plugin's own options, then the rules
that span fields) before anything runs; each problem becomes one line naming the file, the
YAML line, the dotted field path and what was expected. Hostile files (any bytes, any size,
deep nesting, alias bombs) are refused in milliseconds, before any value is built.
"""

from __future__ import annotations

import copy
import hashlib
import importlib.metadata as md
import inspect
import json
import re
import stat
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import permutations
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from regime.core.interfaces import Environment, truth_delay_problem
from regime.core.registry import PluginError, Registry
from regime.core.versions import pipeline

MAX_MATRIX_BYTES = 1 << 20  # a matrix is a few KB; anything larger is not one
MAX_DEPTH = 32  # nesting levels (a matrix needs about 6)
MAX_NODES = 100_000  # YAML values after expanding aliases (alias bombs)
EPISODE_BUDGET = 10**6  # default; a larger matrix needs --yes (or --max-episodes)
MAX_SEED = 2**31 - 1  # seeds feed numpy and torch generators
MAX_HORIZON = 100_000  # steps per episode (the paper uses 200 and 300)

Seed = Annotated[int, Field(ge=0, le=MAX_SEED)]
Tolerance = Annotated[int, Field(ge=0)]


def _invalid(message: str) -> PydanticCustomError:
    return PydanticCustomError("matrix_rule", message)


def _distinct(values: list, what: str) -> list:
    seen = set()
    for value in values:
        key = json.dumps(value)
        if key in seen:
            raise _invalid(f"{what} {value!r} is listed twice; expected distinct values")
        seen.add(key)
    return values


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PluginRef(Strict):
    name: str = Field(description="A registered name (`regime plugins` lists them).")
    params: dict[str, Any] = Field(
        default_factory=dict, description="The plugin's options, checked by its `Config`.")


class DomainEntry(Strict):
    name: str = Field(description="A registered domain.")
    label: str | None = Field(
        default=None, description="What tables and `train_on` call this entry, unique among "
        "`domains`; null: `name`.")
    horizon: int | None = Field(
        default=None, ge=2, le=MAX_HORIZON,
        description="Steps per episode here; null: the matrix's `horizon`.")
    switch_window: tuple[int, int] | None = Field(
        default=None, description="[start, end] of the scored switch here; null: the "
        "matrix's `switch_window`. The domain checks that its schedule fits the horizon.")
    partners: list[str] | None = Field(
        default=None, description="Partner types to play, distinct, at least two to switch "
        "between; null: every partner type the domain registers.")
    transitions: Literal["all"] | list[tuple[str, str]] = Field(
        default="all", description="[before, after] pairs of two different `partners`, "
        "distinct; `all`: every ordered pair. Test episodes cycle through them.")
    protocol: str = Field(
        default="single-switch", description="How episodes switch: one of the domain's "
        "protocols (Overcooked: `v1`, `v2`; others: `single-switch`).")
    options: dict[str, Any] = Field(
        default_factory=dict, description="The domain's options, checked by its `Config` "
        "(e.g. Overcooked's `layout`).")
    evaluate: bool = Field(
        default=True, description="false: no cells here, only training episodes for a "
        "detector's `train_on`. At least one domain is evaluated.")
    adapter: PluginRef | None = Field(
        default=None, description="The adapter of this domain's cells (a detector entry's "
        "`adapter` wins); null: the matrix's `adapter`.")

    @field_validator("partners")
    @classmethod
    def _distinct_partners(cls, value: list[str] | None) -> list[str] | None:
        if value is not None and not value:
            raise _invalid("expected at least two partner types, or leave the field out for "
                           "every type the domain registers; got an empty list")
        return None if value is None else _distinct(value, "partner type")

    @field_validator("transitions")
    @classmethod
    def _some_transitions(cls, value):
        if value != "all":
            if not value:
                raise _invalid("expected at least one [before, after] transition, or 'all'")
            _distinct([list(p) for p in value], "transition")
        return value

    @property
    def key(self) -> str:
        return self.label or self.name


class DetectorEntry(Strict):
    name: str = Field(description="A registered detector.")
    label: str | None = Field(
        default=None, description="What tables call this entry (e.g. an ablation), unique "
        "among `detectors`; null: `name`.")
    params: dict[str, Any] = Field(
        default_factory=dict, description="The detector's options, checked by its `Config` "
        "(a learned detector's: docs/plugins.md).")
    train_on: str | None = Field(
        default=None, description="The label of the domain entry to fit and calibrate on "
        "(cross-domain evaluation); null: each evaluated domain itself.")
    adapter: PluginRef | None = Field(
        default=None, description="The adapter of this detector's cells; null: the domain "
        "entry's, else the matrix's.")

    @property
    def key(self) -> str:
        return self.label or self.name


class Training(Strict):
    """Shared by every learned detector (paper Sec. "Training objective")."""

    train_episodes: int = Field(
        default=240, ge=1, description="Open-loop training episodes per seed.")
    val_episodes: int = Field(
        default=48, ge=1, description="Validation episodes per seed, from disjoint seeds; "
        "calibration uses them too.")
    epochs: int = Field(default=50, ge=1, description="Passes over the training set (paper: 50).")
    batch_size: int = Field(default=64, ge=1, description="Sequences per update (paper: 64).")
    lr: float = Field(default=1e-3, gt=0, description="Adam learning rate (paper: 1e-3).")
    weight_decay: float = Field(
        default=1e-4, ge=0, description="Adam weight decay (paper: 1e-4).")
    lambda_type: float = Field(
        default=1.0, ge=0, description="Weight of the type cross-entropy in the loss (paper: "
        "lambda_theta = 1).")
    lambda_switch: float = Field(
        default=2.0, ge=0, description="Weight of the switch binary cross-entropy (paper: "
        "lambda_s = 2).")
    window: int = Field(
        default=50, ge=2, description="T: steps of a training window, and a window-mode "
        "detector's context (paper Table \"Inference\": T = 50).")


class Calibration(Strict):
    """How a detector's alarm threshold is chosen on validation episodes (docs/metrics.md)."""

    tolerance: int = Field(
        default=3, ge=0, description="K: the threshold maximises switch F1 at +-K steps.")
    criterion: Literal["f1"] = Field(
        default="f1", description="What the threshold maximises: switch F1.")


class OpenLoop(Strict):
    """Open-loop scoring episodes per (evaluated domain, seed), shared by every detector of
    it (seeds disjoint from training, validation and test): each fitted, calibrated detector
    streams them and its switch score s_t is stored, for the threshold-free detection
    table and figure (docs/metrics.md). 0: none."""

    episodes: int = Field(
        default=0, ge=0, description="Open-loop scoring episodes per evaluated domain and seed.")


class Traces(Strict):
    episodes: int = Field(
        default=4, ge=0, description="N: the first N test episodes of every cell keep step "
        "traces.")
    embeddings: int | None = Field(
        default=None, ge=0, description="M: of those, the first M also keep the detector's "
        "embedding (the bulk of a trace); null: all of them.")


class Output(Strict):
    """A table or figure this matrix feeds: `regime reproduce` builds it from this matrix's
    cells alone, at each tolerance, passing `params` to the builder (e.g. the ablation's
    `reference`). Written as a bare name or as a mapping."""

    name: str = Field(description="A registered table or plot.")
    tolerances: list[Tolerance] | None = Field(
        default=None, description="Tolerances to build it at; null: the matrix's first.")
    params: dict[str, Any] = Field(
        default_factory=dict, description="Options passed to the builder, each one it takes.")

    @model_validator(mode="before")
    @classmethod
    def _from_name(cls, value: Any) -> Any:
        return {"name": value} if isinstance(value, str) else value


class Matrix(Strict):
    name: str = Field(description="What runs, cells and `--matrix` options call the matrix.")
    description: str = Field(default="", description="Free text for the file's readers.")
    db: str = Field(
        default="results.db", description="The SQLite results file, relative to the working "
        "directory; `regime run --db` overrides it.")
    seeds: list[Seed] = Field(
        min_length=1, description="Distinct seeds: one cell per domain, detector and seed, each "
        "with its own training, validation and test episodes.")
    episodes_per_seed: int = Field(
        ge=1, description="Test episodes per cell. `regime run` refuses a matrix of more than "
        f"{EPISODE_BUDGET} episodes in all (test and open-loop) unless given `--yes` or a "
        "larger `--max-episodes`.")
    horizon: int = Field(
        default=200, ge=2, le=MAX_HORIZON, description="Steps per episode (paper Sec. "
        "\"Experimental Setup\": 200); a domain entry may override it.")
    switch_window: tuple[int, int] = Field(
        default=(30, 100), description="[start, end]: the scored switch t_s ~ U[start, end] "
        "(paper: [30, 100]); a domain entry may override it.")
    domains: list[DomainEntry] = Field(min_length=1, description="The domains to play.")
    detectors: list[DetectorEntry] = Field(
        min_length=1, description="The detectors, each run on every evaluated domain.")
    adapter: PluginRef | None = Field(
        default=None, description="What turns a detector's belief and alarms into the ego's "
        "strategy; null: the registered default adapter.")
    backbone: PluginRef | None = Field(
        default=None, description="The frozen feature extractor under every learned "
        "detector; null: the registered default backbone.")
    training: Training = Field(
        default=Training(), description="Shared by every learned detector.")
    calibration: Calibration = Field(
        default=Calibration(), description="How alarm thresholds are chosen.")
    traces: Traces = Field(default=Traces(), description="Which test episodes keep step traces.")
    openloop: OpenLoop = Field(
        default=OpenLoop(), description="Open-loop scoring episodes (threshold-free tables).")
    tolerances: list[Tolerance] = Field(
        default_factory=lambda: [3, 5], min_length=1, description="K: an alarm within +-K "
        "steps of the switch detects it. The first is what `regime run --table` and an output "
        "without `tolerances` use.")
    tables: list[Output] = Field(
        default_factory=list, description="Tables `regime reproduce` builds from this "
        "matrix's cells.")
    figures: list[Output] = Field(
        default_factory=list, description="Figures `regime reproduce` draws from them.")

    @field_validator("seeds")
    @classmethod
    def _distinct_seeds(cls, value: list[int]) -> list[int]:
        return _distinct(value, "seed")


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


def _field_path(loc: tuple[Any, ...], data: Any) -> tuple[Any, ...]:
    """pydantic's error location without the names it gives union branches (e.g. the
    `list[tuple[str, str]]` of transitions: 'all' | list): a string part that indexes a value
    that is not a mapping, or that names a type, is a branch."""
    out = []
    for part in loc:
        if isinstance(part, str) and (not isinstance(data, dict) or "[" in part
                                      or part.startswith("function-")):
            continue
        out.append(part)
        if isinstance(data, dict):
            data = data.get(part)
        elif isinstance(data, list) and isinstance(part, int) and part < len(data):
            data = data[part]
        else:
            data = None
    return tuple(out)


def _problems(source: Source, exc: ValidationError, prefix=(), data: Any = None) -> list[str]:
    """One line per field: the alternatives of a union are joined by "or"."""
    messages: dict[tuple[Any, ...], list[str]] = {}
    for err in exc.errors():
        loc = tuple(prefix) + _field_path(err["loc"], data)
        messages.setdefault(loc, [])
        if _describe(err) not in messages[loc]:
            messages[loc].append(_describe(err))
    return [f"{source.where(loc)}: {format_loc(loc)}: {'; or '.join(found)}"
            for loc, found in messages.items()]


class _Loader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """The safe loader (libyaml where available) with YAML 1.2 scalars: only true/false are
    booleans (`yes`, `no`, `on`, `off` stay strings, so `episodes_per_seed: yes` is an
    error, not 1) and `1e-3` is a float."""


_Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != "tag:yaml.org,2002:bool"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF")
)
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _read_text(path: Path) -> str:
    """The file's text, refusing what cannot be a matrix before reading much of it."""
    try:
        info = path.stat()
        if not stat.S_ISREG(info.st_mode):
            raise MatrixError([f"{path}: not a regular file"])
        if info.st_size > MAX_MATRIX_BYTES:
            raise MatrixError([f"{path}: {info.st_size} bytes; a matrix file is at most "
                               f"{MAX_MATRIX_BYTES} bytes"])
        with path.open("rb") as handle:
            raw = handle.read(MAX_MATRIX_BYTES + 1)
    except OSError as exc:
        raise MatrixError([f"{path}: cannot read: {exc.strerror or exc}"]) from None
    if len(raw) > MAX_MATRIX_BYTES:
        raise MatrixError([f"{path}: more than {MAX_MATRIX_BYTES} bytes; a matrix file is at "
                           f"most {MAX_MATRIX_BYTES} bytes"])
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise MatrixError([f"{path}:{line}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at "
                           f"offset {exc.start})"]) from None


_PLAIN_TAGS = {f"tag:yaml.org,2002:{t}" for t in ("str", "int", "float", "bool", "null", "map",
                                                  "seq", "merge")}


def _check_tree(at: Callable[[int | None], str], root: yaml.Node) -> None:
    """Depth, size after alias expansion, recursive aliases and duplicate keys, checked on
    the node graph without recursion (aliases share nodes, so the graph stays small)."""
    problems: list[tuple[int, str]] = []
    sizes: dict[int, int] = {}  # node id -> values in its expansion
    heights: dict[int, int] = {}  # node id -> nesting levels in its expansion
    stack: list[tuple[yaml.Node, int, bool]] = [(root, 1, False)]
    open_nodes: set[int] = set()
    while stack:
        node, depth, done = stack.pop()
        line = node.start_mark.line + 1
        if done:
            open_nodes.discard(id(node))
            children = _children(node)
            sizes[id(node)] = 1 + sum(sizes[id(c)] for c in children)
            heights[id(node)] = 1 + max((heights[id(c)] for c in children), default=0)
            if sizes[id(node)] > MAX_NODES:
                raise MatrixError([f"{at(line)}: more than {MAX_NODES} values (aliases "
                                   "expanded); a matrix is far smaller"])
            if heights[id(node)] > MAX_DEPTH:  # aliases can nest deeper than the text
                raise MatrixError([f"{at(line)}: nested more than {MAX_DEPTH} levels deep"])
            continue
        if id(node) in sizes:
            continue
        if id(node) in open_nodes:
            raise MatrixError([f"{at(line)}: recursive alias (a value contains itself)"])
        if depth > MAX_DEPTH:
            raise MatrixError([f"{at(line)}: nested more than {MAX_DEPTH} levels deep"])
        open_nodes.add(id(node))
        stack.append((node, depth, True))
        if node.tag not in _PLAIN_TAGS:
            problems.append((line, "unsupported YAML value of type "
                             f"{node.tag.replace('tag:yaml.org,2002:', '!!')}; expected plain "
                             "text, numbers, true/false, lists and mappings (quote a date)"))
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key, _ in node.value:
                if isinstance(key, yaml.ScalarNode) and key.tag != "tag:yaml.org,2002:merge":
                    if key.value in seen:
                        problems.append((key.start_mark.line + 1, f"{key.value}: duplicate key "
                                         f"(first at line {seen[key.value]}); each key may "
                                         "appear once"))
                    seen.setdefault(key.value, key.start_mark.line + 1)
        for child in _children(node):
            stack.append((child, depth + 1, False))
    if problems:
        raise MatrixError([f"{at(line)}: {message}" for line, message in sorted(problems)])


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


def _parse(text: str, at: Callable[[int | None], str]) -> tuple[Any, yaml.Node | None]:
    """YAML text to plain values with the safe loader only, and the node tree for line
    numbers; `at(line)` (None: no line) starts each problem's line."""
    try:
        root = yaml.compose(text, Loader=_Loader)
        if root is None:
            return None, None
        _check_tree(at, root)
        loader = _Loader("")
        try:
            return loader.construct_document(root), root
        finally:
            loader.dispose()
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        position = getattr(exc, "position", None)  # the reader's errors (control characters)
        if mark is not None:
            where = at(mark.line + 1)
        elif isinstance(position, int):
            where = at(text.count(chr(10), 0, position) + 1)
        else:
            where = at(None)
        problem = getattr(exc, "problem", None) or str(exc)
        raise MatrixError([f"{where}: not valid YAML: {' '.join(str(problem).split())}"]) from None
    except RecursionError:  # the pure-Python parser, where libyaml is missing
        raise MatrixError([f"{at(None)}: nested too deeply to parse"]) from None


def read_yaml(path: Path) -> tuple[Any, yaml.Node | None]:
    """Parse with the safe loader only; also return the node tree for line numbers."""
    data, root = _parse(_read_text(path), lambda line: f"{path}:{line}" if line else str(path))
    if not isinstance(data, dict):
        raise MatrixError([f"{path}: expected a mapping of matrix fields at the top level"])
    return data, root


# ----------------------------------------------------------------------------- overrides

_KEY, _PICK = r"[^.\[\]]+", r"\[[^\[\]]+\]"
_PATH = re.compile(rf"{_KEY}(?:{_PICK})*(?:\.{_KEY}(?:{_PICK})*)*")
_STEP = re.compile(r"([^.\[\]]+)|\[([^\[\]]+)\]")
_OVERRIDE_SYNTAX = ("keys joined by '.', a list entry as [LABEL] (its label, else its name) or "
                   "[INDEX]; e.g. detectors[oracle].params.delay")


@dataclass(frozen=True)
class Override:
    """One `--set PATH=VALUE`: `steps` are ("key", name), ("index", i) or ("label", text)."""

    text: str
    steps: tuple[tuple[str, Any], ...]
    value: Any


def parse_override(text: str) -> Override:
    """PATH=VALUE (split at the first `=`), VALUE read as YAML 1.2 like the file is."""
    path, sep, raw = text.partition("=")
    if not sep:
        raise MatrixError([f"--set: expected PATH=VALUE (e.g. training.epochs=5); got {text!r}"])
    if not _PATH.fullmatch(path):
        raise MatrixError([f"--set {text}: {path!r} is not a path; expected {_OVERRIDE_SYNTAX}"])
    steps = []
    for key, pick in _STEP.findall(path):
        if key:
            steps.append(("key", key))
        elif pick.isascii() and pick.isdigit():
            steps.append(("index", int(pick)))
        else:
            steps.append(("label", pick))
    value, _ = _parse(raw, lambda line: f"--set {text}")
    return Override(text, tuple(steps), value)


def _held(value: Any) -> str:
    if isinstance(value, dict | list):
        return "a mapping" if isinstance(value, dict) else f"a list of {len(value)}"
    shown = "null" if value is None else json.dumps(value)
    return shown if len(shown) <= 40 else shown[:37] + "..."


def _apply(data: dict[str, Any], override: Override) -> tuple[Any, ...]:
    """Set `override` in `data` (changed in place), creating absent (or null) keys of
    mappings on its way; return the field path, labels resolved to indices, of the first
    part it created, else of what it set: every value under that came from it."""
    node: Any = data
    loc: list[Any] = []
    origin: tuple[Any, ...] | None = None
    for n, (kind, part) in enumerate(override.steps):
        here, last = format_loc(tuple(loc)), n == len(override.steps) - 1
        if kind == "key":
            if not isinstance(node, dict):
                raise ValueError(f"{here} holds {_held(node)}; .{part} needs a mapping")
            if node.get(part) is None and origin is None:
                origin = (*loc, part)
            if last:
                node[part] = override.value
            elif node.get(part) is None:
                node[part] = {}
        else:
            if not isinstance(node, list):
                raise ValueError(f"{here} holds {_held(node)}; [{part}] needs a list")
            if kind == "index" and part >= len(node):
                raise ValueError(f"{here} has {len(node)} entries; there is no {here}[{part}]")
            if kind == "label":
                found = [i for i, e in enumerate(node)
                         if isinstance(e, dict) and (e.get("label") or e.get("name")) == part]
                if len(found) != 1:
                    keys = [str(e.get("label") or e.get("name")) for e in node
                            if isinstance(e, dict)]
                    which = (f"no entry of {here} is" if not found
                             else f"{len(found)} entries of {here} are")
                    raise ValueError(f"{which} labelled {part!r} (an entry's label, else its "
                                     f"name: {', '.join(keys) or 'none'}); or address it as "
                                     f"{here}[INDEX]")
                part = found[0]
            if last:
                node[part] = override.value
        loc.append(part)
        if not last:
            node = node[part]
    return origin or tuple(loc)


@dataclass(frozen=True)
class Source:
    """Where a matrix's values came from, for its problem lines: the file's YAML line, or
    the `--set` that gave the value (the file's line would point at what it replaced).
    `overrides` pairs each applied `--set` text with the field path it originates."""

    path: Path
    root: yaml.Node | None
    overrides: tuple[tuple[tuple[Any, ...], str], ...] = ()

    def where(self, loc: tuple[Any, ...]) -> str:
        for origin, text in reversed(self.overrides):  # the last one to set it wins
            if loc[:len(origin)] == origin:
                return f"{self.path}: --set {text}"
        line = _line_of(self.root, loc)
        return f"{self.path}:{line}" if line else str(self.path)


def read_matrix(path: str | Path, overrides: Sequence[str] = ()) -> tuple[dict[str, Any], Source]:
    """A matrix file's mapping with `overrides` (`--set PATH=VALUE` texts) applied in
    order, before any validation, so the result is validated exactly as a file would be;
    and the Source its problem lines are placed by."""
    parsed, problems = [], []
    for text in overrides:
        try:
            parsed.append(parse_override(text))
        except MatrixError as exc:
            problems += exc.problems
    if problems:
        raise MatrixError(problems)
    path = Path(path)
    data, root = read_yaml(path)
    original = copy.deepcopy(data)
    origins = []
    for override in parsed:
        try:
            origins.append((_apply(data, override), override.text))
        except ValueError as exc:
            problems.append(f"{path}: --set {override.text}: {exc}")
    if problems:
        raise MatrixError(problems)
    if data != original and data.get("name") == original.get("name") and \
            isinstance(data.get("name"), str):
        # a matrix's latest run defines its current cells: a variant run under the file's
        # own name would mark the file's cells superseded (and `regime prune` would delete
        # them), so a variant is a matrix of its own, named by what it changes
        data["name"] = f"{data['name']}+set-{content_hash(data, length=7)}"
    return data, Source(path, root, tuple(origins))


class _Dumper(yaml.SafeDumper):
    """Quotes exactly the strings `_Loader` would read as something else (YAML 1.2)."""


_Dumper.yaml_implicit_resolvers = {k: list(v) for k, v in _Loader.yaml_implicit_resolvers.items()}


def dump_yaml(data: Any) -> str:
    """`data` as YAML that `read_yaml` reads back to the same values."""
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, allow_unicode=True,
                     default_flow_style=None)


def _validated(model: type[BaseModel], data: Any) -> BaseModel:
    """Validate as JSON in strict mode: booleans are not numbers, strings are not numbers,
    and lists stand for tuples (as they must in YAML)."""
    return model.model_validate_json(json.dumps(data, default=repr), strict=True)


def load_matrix(
    path: str | Path, registry: Registry, max_episodes: int | None = EPISODE_BUDGET,
    overrides: Sequence[str] = (),
) -> Matrix:
    """Read and validate a matrix, `overrides` (`--set PATH=VALUE`) applied first, including
    every plugin's options and the rules that span fields; refuse one that would run more
    than `max_episodes` episodes (None: no limit). Raise MatrixError with every problem."""
    data, source = read_matrix(path, overrides)
    try:
        matrix = _validated(Matrix, data)
    except ValidationError as exc:
        raise MatrixError(_problems(source, exc, data=data)) from None
    assert isinstance(matrix, Matrix)
    problems = validate_plugins(matrix, registry, source)
    if not problems:
        problems = transfer_problems(matrix, registry, source)
    if not problems and max_episodes is not None:
        test, open_loop = episode_count(matrix, registry)
        if test + open_loop > max_episodes:
            loc = ("episodes_per_seed",)
            problems.append(
                f"{source.where(loc)}: episodes_per_seed: the matrix would run "
                f"{test + open_loop} episodes ({test} test, {open_loop} open-loop), "
                f"more than the budget of {max_episodes}; pass --yes to run it anyway"
            )
    if problems:
        raise MatrixError(problems)
    return matrix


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


def _check_config(cls: Any, params: dict, source: Source, loc) -> list[str]:
    try:
        _validated(cls.Config, params)
    except ValidationError as exc:
        return _problems(source, exc, prefix=loc, data=params)
    return []


def validate_plugins(matrix: Matrix, registry: Registry, source: Source) -> list[str]:
    """Every plugin a matrix names exists, loads and accepts its options, and the rules that
    span fields hold (labels, transitions, schedules within the horizon, adapter mappings)."""
    problems: list[str] = []

    def report(loc: tuple, message: str) -> None:
        problems.append(f"{source.where(loc)}: {format_loc(loc)}: {message}")

    def get(kind: str, name: str, loc: tuple, domain: str | None = None):
        try:
            return registry.get(kind, name, domain)
        except PluginError as exc:
            report(loc, str(exc))
            return None

    if not any(d.evaluate for d in matrix.domains):
        report(("domains",), "at least one domain must have evaluate: true")
    for field_name, entries in (("domains", matrix.domains), ("detectors", matrix.detectors)):
        seen: set[str] = set()
        for i, entry in enumerate(entries):
            if entry.key in seen:
                field = "label" if entry.label else "name"
                report((field_name, i, field), f"label {entry.key!r} is used twice; "
                       "give each entry a distinct label")
            seen.add(entry.key)

    domain_keys = {d.key for d in matrix.domains}
    described: dict[int, Any] = {}  # domain entry index -> DomainInfo (None: unknown)
    for i, entry in enumerate(matrix.domains):
        cls = get("domain", entry.name, ("domains", i, "name"))
        if cls is None:
            continue
        config_problems = _check_config(cls, entry.options, source, ("domains", i, "options"))
        problems += config_problems
        known = registry.names("partner", domain=entry.name)
        for j, partner in enumerate(entry.partners or []):
            if partner not in known:
                report(("domains", i, "partners", j), f"unknown partner type {partner!r} for "
                       f"domain {entry.name!r}; known: {', '.join(sorted(known)) or 'none'}")
        partners = entry.partners or sorted(known)
        if entry.transitions != "all":
            for j, pair in enumerate(entry.transitions):
                bad = [p for p in pair if p not in partners]
                if bad or pair[0] == pair[1]:
                    report(("domains", i, "transitions", j), "expected two different partner "
                           f"types from {sorted(partners)}; got {list(pair)}")
        elif len(partners) < 2:
            loc = ("domains", i, "partners") if entry.partners else ("domains", i, "name")
            report(loc, "transitions 'all' needs at least two partner types to switch "
                   f"between; got {list(partners)}")
        protocols = getattr(cls, "protocols", ("single-switch",))
        if entry.protocol not in protocols:
            report(("domains", i, "protocol"),
                   f"expected one of {list(protocols)}; got {entry.protocol!r}")
        window = entry.switch_window or matrix.switch_window
        horizon = entry.horizon or matrix.horizon
        usable = not config_problems and entry.protocol in protocols
        # with unusable options only the rule every domain shares can be checked
        checker = cls if usable else Environment
        config = cls.Config.model_validate(entry.options) if usable else None
        try:
            for loc, message in checker.check_schedule(config, horizon, window, entry.protocol):
                if loc[0] in ("switch_window", "horizon") and getattr(entry, loc[0]) is None:
                    report(loc, message)  # the matrix-wide value
                else:
                    report(("domains", i, *loc), message)
            if usable:
                described[i] = cls.describe(config, tuple(partners))
        except Exception as exc:  # a plugin's own check failing is the plugin's problem
            report(("domains", i, "partners") if entry.partners else ("domains", i, "name"),
                   f"{type(exc).__name__}: {exc}" if not isinstance(exc, ValueError) else str(exc))
    for i, entry in enumerate(matrix.detectors):
        cls = get("detector", entry.name, ("detectors", i, "name"))
        if cls is not None:
            found = _check_config(cls, entry.params, source, ("detectors", i, "params"))
            problems += found
            if not found and cls.privileged:
                _check_truth_delay(cls, entry.params, described, report, ("detectors", i))
        if entry.train_on is not None and entry.train_on not in domain_keys:
            report(("detectors", i, "train_on"), "expected the label of a domain in this "
                   f"matrix ({', '.join(sorted(domain_keys))}); got {entry.train_on!r}")
        if entry.adapter is not None:
            acls = get("adapter", entry.adapter.name, ("detectors", i, "adapter", "name"))
            if acls is not None:
                loc = ("detectors", i, "adapter", "params")
                found = _check_config(acls, entry.adapter.params, source, loc)
                problems += found
                if not found:
                    _check_adapter(acls, entry.adapter.params, described, matrix, report, loc)
    for field_name in ("adapter", "backbone"):
        try:
            ref = chosen(matrix, field_name, registry)
        except PluginError as exc:
            report((field_name,), f"{exc}; expected {field_name}: {{name: NAME}}")
            continue
        cls = get(field_name, ref.name, (field_name, "name"))
        if cls is not None:
            found = _check_config(cls, ref.params, source, (field_name, "params"))
            problems += found
            used = any(d.adapter is None for d in matrix.detectors)
            if field_name == "adapter" and used and not found:
                plain = {i: v for i, v in described.items() if matrix.domains[i].adapter is None}
                _check_adapter(cls, ref.params, plain, matrix, report, (field_name, "params"))
    for i, entry in enumerate(matrix.domains):  # a domain's own adapter, in that domain
        if entry.adapter is None:
            continue
        acls = get("adapter", entry.adapter.name, ("domains", i, "adapter", "name"))
        if acls is not None:
            loc = ("domains", i, "adapter", "params")
            found = _check_config(acls, entry.adapter.params, source, loc)
            problems += found
            if not found and i in described:
                _check_adapter(acls, entry.adapter.params, {i: described[i]}, matrix, report,
                               loc)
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
                    report((field_name, i, "params", key),
                           f"{kind} {output.name!r} takes no option {key!r}")
    return list(dict.fromkeys(problems))


def _check_truth_delay(cls, params, described, report, loc) -> None:
    """A privileged detector's `truth_delay` as built for each domain (it may derive from its
    params): a negative one would let the control read the partner's future type."""
    config = cls.Config.model_validate(params)
    for info in {id(v): v for v in described.values() if v is not None}.values():
        try:
            problem = truth_delay_problem(cls(config, info))
        except Exception as exc:  # a plugin's own constructor failing is the plugin's problem
            problem = f"detector could not be built: {type(exc).__name__}: {exc}"
        if problem is not None:
            report((*loc, "params"), problem)
            return


def _check_adapter(cls, params, described, matrix, report, loc) -> None:
    """An adapter's options against every domain it acts in (e.g. a strategy mapping that
    names a strategy the domain does not have)."""
    config = cls.Config.model_validate(params)
    for i, info in described.items():
        if info is None or not matrix.domains[i].evaluate:
            continue
        try:
            found = cls.check(config, info)
        except Exception as exc:  # a plugin's own check failing is the plugin's problem
            found = [((), f"adapter check failed: {type(exc).__name__}: {exc}")]
        for sub, message in found:
            report((*loc, *sub), f"{message} (domain {matrix.domains[i].key!r})")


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
    identity = _Identities(registry)
    domains = {d.key: resolve_domain(matrix, d, registry) for d in matrix.domains}
    entries = {d.key: d for d in matrix.domains}
    cells = []
    evaluated = {d.key for d in matrix.domains if d.evaluate}
    default_adapter, backbone = (chosen(matrix, f, registry) for f in ("adapter", "backbone"))
    for dkey, domain in domains.items():
        if dkey not in evaluated:
            continue
        for det in matrix.detectors:
            cls = registry.get("detector", det.name)
            adapter_ref = det.adapter or entries[dkey].adapter or default_adapter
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
                bcls = registry.get("backbone", backbone.name)
                spec["backbone"] = {
                    "name": backbone.name,
                    "params": bcls.Config.model_validate(backbone.params).model_dump(
                        mode="json"
                    ),
                }
                code["backbone"] = identity("backbone", backbone.name)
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
                        openloop=matrix.openloop.episodes,
                    )
                )
    return cells
