"""How a matrix's problems are told: MatrixError, where a value came from (Source: the YAML
line or the `--set` that gave it), dotted field paths, and strict validation whose pydantic
errors become one problem line per field.

Shared by loading.py and checks.py, so neither imports the other's internals.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError


class MatrixError(Exception):
    """One or more problems in a matrix file; `problems` is one line each."""

    def __init__(self, problems: list[str]):
        super().__init__("\n".join(problems))
        self.problems = problems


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


def problem_lines(source: Source, exc: ValidationError, prefix=(),
                  data: Any = None) -> list[str]:
    """One line per field: the alternatives of a union are joined by "or"."""
    messages: dict[tuple[Any, ...], list[str]] = {}
    for err in exc.errors():
        loc = tuple(prefix) + _field_path(err["loc"], data)
        messages.setdefault(loc, [])
        if _describe(err) not in messages[loc]:
            messages[loc].append(_describe(err))
    return [f"{source.where(loc)}: {format_loc(loc)}: {'; or '.join(found)}"
            for loc, found in messages.items()]


def validated(model: type[BaseModel], data: Any) -> BaseModel:
    """Validate as JSON in strict mode: booleans are not numbers, strings are not numbers,
    and lists stand for tuples (as they must in YAML)."""
    return model.model_validate_json(json.dumps(data, default=repr), strict=True)
