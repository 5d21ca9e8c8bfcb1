"""What the runner, store and matrix tests share: a small valid matrix and the rows a run
stores, read in a fixed order so two runs compare row for row."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import sqlite_utils

# A valid matrix at toy size (the real Overcooked domain); tests edit a copy of its text.
SMALL_MATRIX = """\
name: small
seeds: [0, 1]
episodes_per_seed: 3
horizon: 60
switch_window: [20, 40]
domains:
  - name: overcooked
    protocol: v1
    options: {layout: cramped_room}
detectors:
  - name: no-detect
  - name: oracle
    params: {delay: 1}
"""

VOLATILE = frozenset({"run_id", "wall_s"})  # episode columns that differ between equal runs


def stored_rows(db_path: Path, cells: Sequence[str] | None = None) -> tuple[list, list, list]:
    """Episodes (without VOLATILE columns), their metrics and their traces, ordered by cell
    and episode; `cells`: only these cell hashes."""
    db = sqlite_utils.Database(db_path)
    where, args = "", []
    if cells is not None:
        where, args = f"where cell_hash in ({','.join('?' * len(cells))})", list(cells)

    def rows(table: str, order: str) -> list[dict]:
        return list(db.query(f"select * from {table} {where} order by {order}", args))

    episodes = [{k: v for k, v in r.items() if k not in VOLATILE}
                for r in rows("episodes", "cell_hash, idx")]
    return (episodes, rows("episode_metrics", "cell_hash, idx, name"),
            rows("traces", "cell_hash, idx"))
