"""docs/matrix.md, the matrix format's reference, generated from the pydantic schema in
core/matrix/schema.py (`regime docs matrix > docs/matrix.md`; tests/test_matrix_doc.py fails
when the committed file is stale). Types and constraints come from the JSON schema, defaults and
descriptions from the fields themselves."""

from __future__ import annotations

import inspect
import json
from typing import Any

from pydantic import BaseModel

from regime.core.matrix import Matrix

INTRO = """\
`regime run MATRIX` and `regime validate MATRIX` read one YAML file of the fields below. The
file is validated whole before anything runs: an unknown key, a value of the wrong type or
out of range, a plugin that does not exist or options it does not take are each reported as
one line with the file, the YAML line and the dotted field path (`detectors[0].params.hiden`),
exit code 2. YAML 1.2 scalars: only `true`/`false` are booleans (`yes` is a string) and `1e-3`
is a number. Lists stand for pairs (`switch_window: [30, 100]`). The options of a plugin
(`params`, a domain's `options`) are checked by the plugin's own `Config`; `regime plugins`
lists the plugins, and [plugins.md](plugins.md) shows how one declares its options and lists
those every learned detector shares. `--set PATH=VALUE` changes a value of the file before it is
validated (`--set 'detectors[ua-tom].params.epochs=5'`; README, [Changing a matrix on the
command line](../README.md#changing-a-matrix-on-the-command-line)); a problem in it names the
`--set` instead of a line."""

_BOUNDS = {"minimum": ">= {}", "exclusiveMinimum": "> {}", "maximum": "<= {}",
           "exclusiveMaximum": "< {}", "minItems": "at least {} entries", "maxItems":
           "at most {} entries"}


def models(root: type[BaseModel]) -> dict[type[BaseModel], list[str]]:
    """Every model reachable from `root`, in the order met, with the YAML paths it sits at."""
    found: dict[type[BaseModel], list[str]] = {root: []}
    queue = [(root, "")]
    while queue:
        model, at = queue.pop(0)
        for name, info in model.model_fields.items():
            path = f"{at}.{name}" if at else name
            for sub, suffix in _nested(info.annotation):
                if sub not in found:
                    found[sub] = []
                    queue.append((sub, path + suffix))
                found[sub].append(path + suffix)
    return found


def _nested(annotation: Any) -> list[tuple[type[BaseModel], str]]:
    """The models inside an annotation: (model, "[i]" when it is a list's entry, else "")."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [(annotation, "")]
    origin = getattr(annotation, "__origin__", None)
    out = []
    for arg in getattr(annotation, "__args__", ()):
        out += [(model, "[i]" if origin is list else suffix) for model, suffix in _nested(arg)]
    return out


def _type(schema: dict[str, Any]) -> str:
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[1]
        return f"[{name}](#{name.lower()})"
    if "anyOf" in schema:
        return " or ".join(_type(branch) for branch in schema["anyOf"])
    if "const" in schema:
        return f"`{schema['const']}`"
    kind = schema["type"]
    if kind == "array" and "prefixItems" in schema:
        return "[" + ", ".join(_type(item) for item in schema["prefixItems"]) + "]"
    if kind == "array":
        return f"list of {_type(schema['items'])}"
    return "mapping" if kind == "object" else kind


def _constraints(schema: dict[str, Any]) -> str:
    out = []
    for branch in schema.get("anyOf", [schema]):
        for key, text in _BOUNDS.items():
            if key in branch and not (key.endswith("Items") and "prefixItems" in branch):
                out.append("non-empty" if text.startswith("at least") and branch[key] == 1
                           else text.format(branch[key]))
        inner = _constraints(branch["items"]) if "items" in branch else ""
        if inner:
            out.append(f"each {inner}")
    return ", ".join(out)


def _default(info: Any) -> str:
    if info.is_required():
        return "required"
    value = info.get_default(call_default_factory=True)
    if isinstance(value, BaseModel):
        value = value.model_dump(mode="json", exclude_defaults=True)
    if isinstance(value, str) and value:
        return f"`{value}`"
    return f"`{json.dumps(value)}`"


def _section(model: type[BaseModel], paths: list[str], schema: dict[str, Any]) -> list[str]:
    lines = [f"## {model.__name__}", ""]
    where = ", ".join(f"`{p}`" for p in paths) if paths else "the top level of the file"
    doc = model.__dict__.get("__doc__")
    lines += [f"At {where}." + (f" {' '.join(inspect.cleandoc(doc).split())}" if doc else ""),
              "", "| field | type | default | constraint | description |",
              "| --- | --- | --- | --- | --- |"]
    for name, info in model.model_fields.items():
        prop = schema["properties"][name]
        lines.append(f"| `{name}` | {_type(prop)} | {_default(info)} | {_constraints(prop)} | "
                     f"{info.description or ''} |")
    return lines + [""]


def reference(example_name: str, example: str) -> str:
    """The Markdown of docs/matrix.md, with the matrix file `example` shown as its example."""
    schema = Matrix.model_json_schema()
    lines = ["# The matrix format", "",
             "<!-- Generated from core/matrix/schema.py by `regime docs matrix > docs/matrix.md`; "
             "do not edit. -->", "", INTRO, "", "## Example", "",
             f"`{example_name}`:", "", "```yaml", example.rstrip("\n"), "```", ""]
    for model, paths in models(Matrix).items():
        own = schema if model is Matrix else schema["$defs"][model.__name__]
        lines += _section(model, paths, own)
    return "\n".join(lines).rstrip("\n") + "\n"
