"""`regime bench store`: sizes measured on a real db predict the size of a bigger run."""

from __future__ import annotations

import sqlite_utils
from typer.testing import CliRunner

from regime.cli import app
from regime.core.benchmarks import store as store_bench
from regime.core.matrix import load_matrix
from regime.core.registry import load_registry
from regime.core.runner import run_matrix
from regime.core.store import Store

MATRIX = """\
name: sizes
seeds: [0]
episodes_per_seed: {episodes}
horizon: 60
switch_window: [30, 40]
traces: {{episodes: {traced}, embeddings: {embedded}}}
training: {{train_episodes: 3, val_episodes: 2, epochs: 1}}
domains:
  - {{name: overcooked, protocol: v1, options: {{layout: cramped_room}}}}
detectors:
  - name: no-detect
  - name: gru
"""


def _size(path):
    db = sqlite_utils.Database(path)
    db.vacuum()
    return db.execute("pragma page_count").fetchone()[0] * db.execute(
        "pragma page_size").fetchone()[0]


def test_projection_from_a_small_run_predicts_a_bigger_one(tmp_path):
    registry = load_registry()
    small, big = tmp_path / "small.yaml", tmp_path / "big.yaml"
    small.write_text(MATRIX.format(episodes=2, traced=2, embedded="null"))
    big.write_text(MATRIX.format(episodes=6, traced=3, embedded=2))
    run_matrix(small, tmp_path / "small.db")
    sizes = store_bench.measure(tmp_path / "small.db")
    assert set(sizes.traced) == {("overcooked", "no-detect"), ("overcooked", "gru")}
    with_emb, bare, steps = sizes.traced[("overcooked", "gru")]
    assert with_emb > 2 * bare and steps == 2 * 60
    projected = store_bench.project(load_matrix(big, registry), registry, sizes)
    assert (projected["episodes"], projected["traced_steps"]) == (12, 2 * 3 * 60)
    run_matrix(big, tmp_path / "big.db")
    Store.open(tmp_path / "empty.db")
    actual = _size(tmp_path / "big.db") - _size(tmp_path / "empty.db")
    predicted = projected["trace_bytes"] + projected["row_bytes"]
    # what the projection leaves out (runs, run_cells, a page per table) is a few KB here
    assert abs(predicted - actual) / actual < 0.25, (predicted, actual)


def test_bench_store_prints_the_projection_and_enforces_the_limit(tmp_path):
    (tmp_path / "m.yaml").write_text(MATRIX.format(episodes=2, traced=1, embedded="null"))
    run_matrix(tmp_path / "m.yaml", tmp_path / "r.db")
    runner = CliRunner()
    args = ["bench", "store", str(tmp_path / "m.yaml"), "--db", str(tmp_path / "r.db")]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "projected total:" in result.stdout and "under the 150 MB limit" in result.stdout
    over = runner.invoke(app, [*args, "--limit-mb", "0.001"])
    assert over.exit_code == 1 and "OVER" in over.stdout
