"""How big results get: bytes per stored cell, episode and traced step, measured on the rows
of a real db, and the size they project for whole matrices (the paper reproduction).

Sizes are on-disk bytes: the measured rows are copied into fresh databases with the current
schema and each is VACUUMed, so page and index overhead count. Per (domain, detector), a
traced step is measured with and without the embedding (re-encoded without it), since
matrices keep embeddings for only some traced episodes (`traces.embeddings`).
"""

from __future__ import annotations

import sqlite3
import tempfile
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from regime.core import traces as codec
from regime.core.matrix import Matrix, expand
from regime.core.registry import Registry
from regime.core.results import read_traces
from regime.core.store import Store, trace_row

SAMPLE_EPISODES = 2000  # per domain: enough for a stable per-episode size


@dataclass
class Sizes:
    """Measured on-disk bytes per unit; `traced` is per (domain, detector): (bytes per step
    with the embedding, without it, steps measured)."""

    cell: dict[str, float] = field(default_factory=dict)  # per domain
    episode: dict[str, float] = field(default_factory=dict)  # per domain, metrics included
    traced: dict[tuple[str, str], tuple[float, float, int]] = field(default_factory=dict)


def _size(db: Any) -> int:
    """Bytes the database occupies once VACUUMed (pages in use, WAL included)."""
    db.vacuum()
    return db.execute("pragma page_count").fetchone()[0] * db.execute(
        "pragma page_size").fetchone()[0]


def _copy_rows(src: Any, dst: Any, table: str, where: str, args: list[Any]) -> int:
    rows = list(src.query(f"select * from {table} where {where}", args))
    dst[table].insert_all(rows)
    return len(rows)


def measure(db_path: Path) -> Sizes:
    """Per-unit sizes from the cells, episodes and traces stored in `db_path` (read only:
    the rows are copied, an older schema is upgraded in the copy)."""
    sizes = Sizes()
    with tempfile.TemporaryDirectory() as tmp:
        source_path = Path(tmp) / "source.db"
        with sqlite3.connect(db_path) as src, sqlite3.connect(source_path) as dst:
            src.backup(dst)
        source = Store.open(source_path, create=False).db
        domains = [r[0] for r in source.execute("select distinct domain from cells")]
        for domain in domains:
            hashes = [r[0] for r in source.execute(
                "select hash from cells where domain = ? order by rowid", [domain])]
            marks = ",".join("?" * len(hashes))
            path = Path(tmp) / f"{domain}.db"
            target = Store.open(path).db
            empty = _size(target)
            _copy_rows(source, target, "cells", f"hash in ({marks})", hashes)
            with_cells = _size(target)
            sizes.cell[domain] = (with_cells - empty) / len(hashes)
            episodes = list(source.query(
                f"select cell_hash, idx from episodes where cell_hash in ({marks}) "
                f"order by cell_hash, idx limit {SAMPLE_EPISODES}", hashes))
            for chunk in range(0, len(episodes), 400):
                part = episodes[chunk:chunk + 400]
                keys = " or ".join("(cell_hash = ? and idx = ?)" for _ in part)
                args = [v for e in part for v in (e["cell_hash"], e["idx"])]
                _copy_rows(source, target, "episodes", keys, args)
                _copy_rows(source, target, "episode_metrics", keys, args)
            with_episodes = _size(target)
            if episodes:
                sizes.episode[domain] = (with_episodes - with_cells) / len(episodes)
            raw: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0])  # full, bare, steps
            detector_of = dict(source.execute(f"select hash, detector from cells "
                                              f"where hash in ({marks})", hashes).fetchall())
            written = 0
            for trace in read_traces(source, hashes):
                row = source.execute("select layout, data from traces where cell_hash = ? and "
                                     "idx = ?", [trace.cell_hash, trace.idx]).fetchone()
                target["traces"].insert({"cell_hash": trace.cell_hash, "idx": trace.idx,
                                         "steps": trace.steps, "layout": row[0],
                                         "data": row[1]})
                bare = trace_row(trace.cell_hash, trace.idx, _steps(trace), keep_embedding=False)
                entry = raw[detector_of[trace.cell_hash]]
                entry[0] += len(row[0]) + len(row[1])
                entry[1] += len(bare["layout"]) + len(bare["data"])
                entry[2] += trace.steps
                written += len(row[0]) + len(row[1])
            if written:
                overhead = (_size(target) - with_episodes) / written  # pages, keys, index
                for detector, (full, bare_bytes, steps) in raw.items():
                    sizes.traced[(domain, detector)] = (overhead * full / steps,
                                                        overhead * bare_bytes / steps, steps)
    return sizes


def _steps(trace: codec.Trace) -> list[dict[str, Any]]:
    """The per-step records a decoded trace came from (NaN where a value was missing)."""
    out = []
    for t in range(trace.steps):
        step: dict[str, Any] = {"partner_type": trace.partner_type[t]}
        for name, values in (*trace.arrays.items(), *trace.extra.items()):
            group, _, key = name.partition("/")
            if key:
                step.setdefault(group, {})[key] = values[t]
            else:
                step[name] = values[t]
        out.append(step)
    return out


def project(matrix: Matrix, registry: Registry, sizes: Sizes) -> dict[str, Any]:
    """The stored size of a matrix run in full: its cells, every test episode, and each
    cell's traced steps (with and without embeddings). A (domain, detector) pair that was
    not measured takes its domain's largest measured trace size (`estimated` lists them)."""
    total = {"cells": 0, "episodes": 0, "traced_episodes": 0, "traced_steps": 0,
             "trace_bytes": 0.0, "row_bytes": 0.0, "estimated": set(), "missing": set()}
    for cell in expand(matrix, registry):
        domain = cell.domain
        if domain not in sizes.episode:
            total["missing"].add(domain)
            continue
        measured = sizes.traced.get((domain, cell.detector))
        if measured is None:
            known = [v for (d, _), v in sizes.traced.items() if d == domain]
            if not known:
                total["missing"].add(domain)
                continue
            measured = max(known)
            total["estimated"].add(f"{domain}/{cell.detector}")
        with_emb, bare, _ = measured
        traced = min(matrix.traces.episodes, cell.episodes)
        embedded = traced if matrix.traces.embeddings is None else min(matrix.traces.embeddings,
                                                                        traced)
        horizon = cell.spec["domain"]["horizon"]
        total["cells"] += 1
        total["episodes"] += cell.episodes
        total["traced_episodes"] += traced
        total["traced_steps"] += traced * horizon
        total["trace_bytes"] += horizon * (embedded * with_emb + (traced - embedded) * bare)
        total["row_bytes"] += sizes.cell[domain] + cell.episodes * sizes.episode[domain]
    return total
