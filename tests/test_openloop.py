"""Open-loop scoring episodes in a real run (Overcooked, a tiny GRU): the runner streams each
fitted detector over episodes of their own seeds, stores s_t, and the `operating` table reads
them; re-runs add only what is missing."""

from __future__ import annotations

import numpy as np
import pytest
import sqlite_utils
import torch

import regime.core.run.scheduler as scheduler
from regime.core.dataset import generate
from regime.core.factory import make_environment
from regime.core.matrix import expand, load_matrix
from regime.core.registry import load_registry
from regime.core.results import read_openloop
from regime.core.run.jobs import openloop_job
from regime.core.run.tasks import fitted_detector, openloop_task

MATRIX = """\
name: openloop
seeds: [0]
episodes_per_seed: 2
horizon: 60
switch_window: [20, 40]
training: {{train_episodes: 4, val_episodes: 2, epochs: 1, batch_size: 8, window: 20}}
openloop: {{episodes: {n}}}
domains:
  - {{name: overcooked, label: kitchen, protocol: v1, options: {{layout: cramped_room}}}}
detectors:
  - name: oracle
  - {{name: gru, params: {{hidden: 8}}}}
  - name: no-detect
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("openloop")
    path = folder / "openloop.yaml"
    path.write_text(MATRIX.format(n=3))
    db = folder / "r.db"
    scheduler.run_matrix(path, db, workers=1)
    return path, db


def cells_by_detector(path):
    registry = load_registry()
    return {c.detector: c for c in expand(load_matrix(path, registry), registry)}


def test_every_cell_scores_the_same_open_loop_episodes_of_their_own_seeds(run):
    path, db = run
    rows = list(sqlite_utils.Database(db)["openloop"].rows_where(order_by="cell_hash, idx"))
    assert len(rows) == 3 * 3
    by_cell: dict[str, list] = {}
    for row in rows:
        by_cell.setdefault(row["cell_hash"], []).append(row)
    seeds = {tuple(r["seed"] for r in cell_rows) for cell_rows in by_cell.values()}
    assert len(seeds) == 1  # paired: every detector faces the same episodes
    (open_seeds,) = seeds
    cell = cells_by_detector(path)["gru"]
    env = make_environment(cell.spec["domain"], load_registry())
    fitted = [generate(env, cell.spec["domain"], 0, split, n, code=cell.spec["code"]["domain"])
              for split, n in (("train", 4), ("val", 2))]
    env.close()
    test_seeds = {r["seed"] for r in sqlite_utils.Database(db)["episodes"].rows}
    used = {int(s) for d in fitted for s in d.seeds} | test_seeds
    assert not used & set(open_seeds)


def test_stored_scores_are_the_detectors_switch_probabilities(run):
    path, db = run
    cells = cells_by_detector(path)
    scores = read_openloop(sqlite_utils.Database(db), [c.hash for c in cells.values()])
    oracle = scores[cells["oracle"].hash]
    for s, changes in zip(oracle.scores, oracle.change_times, strict=True):
        expected = np.zeros(60)
        expected[[c + 1 for c in changes]] = 1.0
        np.testing.assert_array_equal(s, expected)
    assert not scores[cells["no-detect"].hash].scores.any()
    # the GRU's streamed scores equal its full forward over the same episodes
    detector, _, _ = fitted_detector(cells["gru"])
    domain, seed, split, n, code = openloop_job(cells["gru"])
    env = make_environment(domain, load_registry())
    data = generate(env, domain, seed, split, n, code=code)
    env.close()
    full = torch.sigmoid(detector.forward_episodes(data.obs, data.previous_actions())
                         .switch_logits).numpy()
    np.testing.assert_allclose(scores[cells["gru"].hash].scores, full, atol=1e-5)
    assert scores[cells["gru"].hash].switch_times == [int(t) for t in data.switch_times]


def test_operating_table_from_the_run(run):
    _, db = run
    table = load_registry().get("table", "operating")(sqlite_utils.Database(db), tolerance=3)
    rows = {r["Method"]: r for r in table.rows}
    assert list(rows) == ["oracle", "gru", "no-detect"]
    assert rows["oracle"]["Area"].mean == 1.0 and rows["no-detect"]["Area"].mean == 0.0
    assert 0.0 <= rows["gru"]["Area"].mean <= 1.0 and rows["gru"]["Episodes"] == 3


def test_reruns_score_only_what_is_missing(run, tmp_path, monkeypatch):
    path, db = run
    before = {(r["cell_hash"], r["idx"]): r["scores"]
              for r in sqlite_utils.Database(db)["openloop"].rows}
    calls = []
    real = openloop_task

    def spy(cell, stored):
        calls.append((cell.detector, list(stored)))
        return real(cell, stored)

    monkeypatch.setattr(scheduler, "openloop_task", spy)  # where run_matrix looks it up
    again = scheduler.run_matrix(path, db, workers=1)
    assert calls == [] and again.episodes_run == 0
    more = tmp_path / "openloop.yaml"
    more.write_text(MATRIX.format(n=5))
    scheduler.run_matrix(more, db, workers=1)
    assert sorted(calls) == [(d, [0, 1, 2]) for d in ("gru", "no-detect", "oracle")]
    after = {(r["cell_hash"], r["idx"]): r["scores"]
             for r in sqlite_utils.Database(db)["openloop"].rows}
    assert len(after) == 3 * 5 and all(after[k] == v for k, v in before.items())
    assert {r["status"] for r in sqlite_utils.Database(db)["cells"].rows} == {"done"}
