"""The `paired` table: a matrix's cells beside other matrices' cells on the very same episodes
(real Overcooked runs, a tiny GRU), compared only on the episodes both played, never paired
across a different domain."""

from __future__ import annotations

import numpy as np
import pytest
import sqlite_utils

import regime.core.runner as runner
from regime import EmptyResult, stats
from regime.core.registry import load_registry

MATRIX = """\
name: {name}
seeds: {seeds}
episodes_per_seed: {episodes}
horizon: 60
switch_window: [20, 40]
training: {{train_episodes: 4, val_episodes: 2, epochs: {epochs}, batch_size: 8, window: 20}}
openloop: {{episodes: 3}}
domains:
  - {{name: overcooked, protocol: v1, options: {{layout: {layout}}}}}
detectors:
  - {{name: gru, params: {{hidden: {hidden}}}}}
"""

TABLES = load_registry()


def table(name, db, **options):
    return TABLES.get("table", name)(sqlite_utils.Database(db), **options)


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    folder = tmp_path_factory.mktemp("paired")
    path = folder / "r.db"
    for name, seeds, episodes, epochs, layout, hidden in (
            ("base", [0, 1], 2, 1, "cramped_room", 8), ("longer", [0, 1], 3, 2, "cramped_room", 8),
            ("elsewhere", [0], 2, 2, "asymmetric_advantages", 8),
            ("wider", [0], 2, 1, "cramped_room", 16)):
        matrix = folder / f"{name}.yaml"
        matrix.write_text(MATRIX.format(name=name, seeds=seeds, episodes=episodes,
                                        epochs=epochs, layout=layout, hidden=hidden))
        runner.run_matrix(matrix, path, workers=1)
    return path


def test_pairs_compare_the_shared_episodes_and_name_what_differs(db):
    result = table("paired", db, matrix="longer")
    assert [(r["Matrix"], r["Seed"], r["Episodes"]) for r in result.rows] == [
        ("base", 0, 2), ("longer", 0, 2), ("base", 1, 2), ("longer", 1, 2),
        ("base", "all", 4), ("longer", "all", 4)]  # longer played 3: only the 2 shared count
    reference, changed = result.rows[:2]
    assert reference["Differs"] is None
    assert changed["Differs"] == result.rows[-1]["Differs"] == "training.epochs 1 → 2"
    # the reference rows are exactly base's own figures (it played just those episodes)
    own = table("perseed", db, matrix="base").rows[0]
    assert [r["Det"].mean for r in result.rows[:4:2]] == [own["S0"], own["S1"]]
    # the changed rows are longer's first two episodes, not its three
    from regime import results

    longer = {c.seed: c for c in results.load_cells(sqlite_utils.Database(db), "longer")}
    base = {c.seed: c for c in results.load_cells(sqlite_utils.Database(db), "base")}
    for seed in (0, 1):
        assert [(e.transition, e.switch_time) for e in base[seed].episodes] == [
            (e.transition, e.switch_time) for e in longer[seed].episodes[:2]]  # the same
    first_two = [e.detection(3).detected for e in longer[0].episodes if e.idx < 2]
    assert changed["Det"].mean == pytest.approx(100 * np.mean(first_two))
    # 'all': the mean and sd over seeds of each side's per-seed figures
    for mean_row, seed_rows in ((result.rows[4], result.rows[0:4:2]),
                                (result.rows[5], result.rows[1:4:2])):
        for column in ("Det", "Area"):
            values = [getattr(r[column], "mean", r[column]) for r in seed_rows]
            assert mean_row[column].mean == pytest.approx(np.mean(values))
            assert mean_row[column].sd == pytest.approx(stats.spread(values))  # tables' sd
    summary = table("paired", db, matrix="longer", seeds=False)
    assert summary.rows == result.rows[4:]  # seeds=False: only the rows over all seeds
    # both scored the same 3 open-loop episodes per seed: their areas are the operating table's
    for row in result.rows[4:]:
        (own_row,) = table("operating", db, matrix=row["Matrix"]).rows
        assert row["Area"].mean == pytest.approx(own_row["Area"].mean)
        assert row["Area"].sd == pytest.approx(own_row["Area"].sd)


def test_a_different_domain_or_detector_configuration_never_pairs(db):
    for matrix in ("elsewhere", "wider"):
        with pytest.raises(EmptyResult, match="no stored cell of another matrix faces"):
            table("paired", db, matrix=matrix)
    base = table("paired", db, matrix="base")
    assert {r["Matrix"] for r in base.rows} == {"base", "longer"}
    with pytest.raises(EmptyResult, match="name the matrix"):
        table("paired", db)


def test_the_report_sets_a_paired_matrix_beside_the_paper_matrix_it_shares_episodes_with(db):
    from regime.plugins.paper import report
    from regime.plugins.paper.claims import load_claims
    from regime.plugins.paper.paper import load_paper

    def render(sources):
        blocks = report.build(sqlite_utils.Database(db), TABLES, load_paper(), load_claims(),
                              sources)
        return report.render(blocks)[0]

    md = render({"paper-main": report.Source("base")})
    part = md[md.index("## Beyond the paper: the same episodes under another configuration"):]
    part = part[:part.index("\n## ", 3)]
    assert ("`regime table --table paired --matrix longer --tolerance 3 --ci --param "
            "seeds=false`") in part
    assert "| gru | all | base |" in part and "| gru | 0 |" not in part
    assert "training.epochs 1 → 2" in part
    assert "elsewhere" not in part  # shares no episodes with base
    runs = md[md.index("## Runs"):]
    assert "| longer |" in runs
    # read from a matrix nothing pairs with, there is no such section
    assert "under another configuration" not in render({"paper-main": report.Source(
        "elsewhere")})
