"""Per-step traces as one compact binary record per episode.

A traced episode is stored as one row: `layout` (JSON: what each array is) and `data` (the
arrays' bytes, each byte-shuffled, then zlib-compressed as one stream). Fields:

- `partner_type`: uint8 index into `layout["types"]`, decoded to the type names;
- `switch_prob` float32, `alarm` uint8;
- `type_probs`, `action_pred`, `partner_action`: float32 (steps, ...);
- `strategy/<name>`, `signals/<name>`, `internals/<name>`: float32 (steps, ...), one per key;
- `embedding`: the bulk of a trace, stored as float16 deviations from the episode's float32
  mean per dimension (`embedding@center`), so the rounding error of each value is at most
  2^-11 of its distance from that mean: dimensions that barely vary keep their spread (the
  separability table fits covariances). Decoded as float32 (center + deviation). Deviations
  outside float16's range stay float32.

A value missing at a step (None, or a key a step did not report) decodes as NaN; a field
absent at every step is not stored. A field whose values are not numbers of one shape is kept
exactly as JSON in the layout (`layout["json"]`). Floats otherwise round-trip exactly at the
stored precision.
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

LAYOUT_VERSION = 1
CODEC = "shuffle+zlib"
GROUPS = ("strategy", "signals", "internals")  # per-step dicts, one array per key
VECTORS = ("type_probs", "action_pred", "partner_action")
HALF_FIELDS = ("embedding",)
HALF_MAX = float(np.finfo(np.float16).max)
ZLIB_LEVEL = 6


@dataclass
class Trace:
    """One traced episode, decoded: arrays by field name (see the module docstring)."""

    cell_hash: str
    idx: int
    partner_type: list[str]
    arrays: dict[str, np.ndarray]
    extra: dict[str, list[Any]]  # fields kept as JSON, per step

    @property
    def steps(self) -> int:
        return len(self.partner_type)

    def group(self, name: str) -> dict[str, np.ndarray]:
        """The arrays of one per-step dict (e.g. "signals"), by key."""
        prefix = name + "/"
        return {k[len(prefix):]: v for k, v in self.arrays.items() if k.startswith(prefix)}


def _numeric(value: Any) -> np.ndarray | None:
    """The value as a float array, or None when it is not a number or array of numbers."""
    if isinstance(value, bool | int | float | np.number | np.bool_):
        return np.asarray(value, dtype=np.float64)
    if isinstance(value, np.ndarray | list | tuple):
        try:
            arr = np.asarray(value)
        except ValueError:  # ragged
            return None
        if arr.dtype.kind in "biuf":
            return arr.astype(np.float64)
    return None


def _stack(values: Sequence[Any]) -> tuple[np.ndarray | None, bool]:
    """(array, exact): float32 values stacked over steps with NaN where missing; exact is
    False when they cannot be (non-numeric or ragged), the array None when all are missing."""
    arrays = [None if v is None else _numeric(v) for v in values]
    if any(a is None and v is not None for a, v in zip(arrays, values, strict=True)):
        return None, False
    present = [a for a in arrays if a is not None]
    if not present:
        return None, True
    shape = present[0].shape
    if any(a.shape != shape for a in present):
        return None, False
    out = np.full((len(values), *shape), np.nan, dtype=np.float64)
    for t, a in enumerate(arrays):
        if a is not None:
            out[t] = a
    return out.astype(np.float32), True


def _halved(name: str, array: np.ndarray) -> dict[str, np.ndarray]:
    """A field as float16 deviations from its float32 per-dimension mean over steps."""
    with np.errstate(invalid="ignore"):
        finite = np.where(np.isfinite(array), array, 0.0)
        count = np.isfinite(array).sum(axis=0)
        center = (finite.sum(axis=0) / np.maximum(count, 1)).astype(np.float32)
    deviation = array - center
    bounded = deviation[np.isfinite(deviation)]
    if bounded.size and np.max(np.abs(bounded)) > HALF_MAX:
        return {name: array}
    return {name: deviation.astype(np.float16), f"{name}@center": center}


def _plain(value: Any) -> Any:
    """JSON-ready: arrays and numpy scalars to lists and numbers, recursively."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def encode(steps: Sequence[Mapping[str, Any]], keep_embedding: bool = True) -> tuple[str, bytes]:
    """(layout JSON, data blob) of one episode's per-step records.

    Each step maps partner_type, switch_prob, alarm, the VECTORS, the GROUPS (dicts) and
    embedding to its value at that step."""
    types = list(dict.fromkeys(str(s["partner_type"]) for s in steps))
    arrays: dict[str, np.ndarray] = {
        "partner_type": np.array([types.index(str(s["partner_type"])) for s in steps],
                                 dtype=np.uint8 if len(types) < 256 else np.uint16),
        "switch_prob": np.array([s["switch_prob"] for s in steps], dtype=np.float32),
        "alarm": np.array([s["alarm"] for s in steps], dtype=np.uint8),
    }
    columns: dict[str, list[Any]] = {name: [s.get(name) for s in steps] for name in VECTORS}
    if keep_embedding:
        columns["embedding"] = [s.get("embedding") for s in steps]
    for group in GROUPS:
        keys = dict.fromkeys(k for s in steps for k in (s.get(group) or {}))
        for key in keys:
            columns[f"{group}/{key}"] = [(s.get(group) or {}).get(key) for s in steps]
    extra: dict[str, list[Any]] = {}
    for name, values in columns.items():
        array, exact = _stack(values)
        if not exact:
            extra[name] = [_plain(v) for v in values]
        elif array is not None:
            arrays.update(_halved(name, array) if name in HALF_FIELDS else {name: array})
    fields, chunks = [], []
    for name, array in arrays.items():
        array = np.ascontiguousarray(array)
        fields.append([name, array.dtype.str, list(array.shape)])
        chunks.append(array.view(np.uint8).reshape(-1, array.itemsize).T.tobytes())
    layout = {"version": LAYOUT_VERSION, "codec": CODEC, "types": types, "fields": fields}
    if extra:
        layout["json"] = extra
    data = zlib.compress(b"".join(chunks), ZLIB_LEVEL)
    return json.dumps(layout, separators=(",", ":")), data


def decode(cell_hash: str, idx: int, layout_text: str, data: bytes) -> Trace:
    layout = json.loads(layout_text)
    if layout.get("version") != LAYOUT_VERSION or layout.get("codec") != CODEC:
        raise ValueError(f"trace {cell_hash}/{idx}: unknown layout "
                         f"{layout.get('version')!r} / {layout.get('codec')!r}")
    raw = zlib.decompress(data)
    arrays: dict[str, np.ndarray] = {}
    offset = 0
    for name, dtype_str, shape in layout["fields"]:
        dtype = np.dtype(dtype_str)
        count = int(np.prod(shape)) if shape else 1
        size = count * dtype.itemsize
        planes = np.frombuffer(raw, np.uint8, size, offset).reshape(dtype.itemsize, count)
        arrays[name] = planes.T.copy().view(dtype).reshape(shape)
        offset += size
    if offset != len(raw):
        raise ValueError(f"trace {cell_hash}/{idx}: {len(raw) - offset} bytes left over")
    for name in [n for n in arrays if n.endswith("@center")]:
        field = name[: -len("@center")]
        arrays[field] = arrays[field].astype(np.float32) + arrays.pop(name)
    types = layout["types"]
    partner_type = [types[i] for i in arrays.pop("partner_type")]
    return Trace(cell_hash, idx, partner_type, arrays, layout.get("json", {}))
