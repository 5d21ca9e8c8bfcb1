"""Reading a matrix file: YAML in (hostile files refused in milliseconds, before any value
is built), `--set PATH=VALUE` overrides applied, then validated whole into a Matrix.

load_matrix is the one entry point that runs every check (schema, plugins, episode budget).
"""

from __future__ import annotations

import copy
import json
import re
import stat
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from regime.core.matrix.checks import transfer_problems, validate_plugins
from regime.core.matrix.expansion import content_hash, episode_count
from regime.core.matrix.problems import MatrixError, Source, format_loc, problem_lines, validated
from regime.core.matrix.schema import EPISODE_BUDGET, Matrix
from regime.core.registry import Registry

MAX_MATRIX_BYTES = 1 << 20  # a matrix is a few KB; anything larger is not one
MAX_DEPTH = 32  # nesting levels (a matrix needs about 6)
MAX_NODES = 100_000  # YAML values after expanding aliases (alias bombs)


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


def load_matrix(
    path: str | Path, registry: Registry, max_episodes: int | None = EPISODE_BUDGET,
    overrides: Sequence[str] = (),
) -> Matrix:
    """Read and validate a matrix, `overrides` (`--set PATH=VALUE`) applied first, including
    every plugin's options and the rules that span fields; refuse one that would run more
    than `max_episodes` episodes (None: no limit). Raise MatrixError with every problem."""
    data, source = read_matrix(path, overrides)
    try:
        matrix = validated(Matrix, data)
    except ValidationError as exc:
        raise MatrixError(problem_lines(source, exc, data=data)) from None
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
