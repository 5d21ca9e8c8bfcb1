"""The report's observability section on a small real db: `regime run` of a tiny Overcooked
paper matrix and `regime bench observability --matrix` of one of its entries. A stored bench
is shown beside a domain entry only when it measured that entry's episodes under today's
code; a stale one (another spec, protocol, seed or partner code) never is."""

from __future__ import annotations

import json

import pytest
from test_report import grid, invoke

from regime import content_hash, results
from regime.core.benchmarks import observability as obs
from regime.core.matrix import expand, load_matrix
from regime.core.registry import load_registry
from regime.core.store import Store
from regime.plugins.overcooked.partners import Reliable
from regime.plugins.paper import report
from regime.plugins.paper.claims import load_claims
from regime.plugins.paper.paper import load_paper

MATRIX = """\
name: paper-overcooked
seeds: [0, 1]
episodes_per_seed: 8
horizon: 80
switch_window: [30, 60]
domains:
  - {name: overcooked, label: Cramped-2, protocol: v2, switch_window: [40, 55],
     options: {layout: cramped_room}}
  - {name: overcooked, label: Cramped-1, protocol: v1, options: {layout: cramped_room}}
detectors:
  - name: oracle
  - name: no-detect
"""
FILES = {"paper-overcooked": "experiments/tiny.yaml"}
SECTION = "## Beyond the paper: what a switch shows in the partner's actions"


@pytest.fixture(scope="module")
def benched(tmp_path_factory):
    root = tmp_path_factory.mktemp("observability")
    db, path = root / "results.db", root / "tiny.yaml"
    path.write_text(MATRIX)
    result = invoke("run", path, "--db", db)
    assert result.exit_code == 0, result.output
    result = invoke("bench", "observability", "--matrix", path, "--domain", "Cramped-2",
                    "--episodes", 8, "--seed", 0, "--format", "json", "--db", db)
    assert result.exit_code == 0, result.output
    return db, path, json.loads(result.output)


def stored(db):
    return Store.open(db, create=False).db


def entry(db, label):
    """The resolved domain spec and seeds of a stored entry, as the report reads them."""
    cells = [c for c in results.load_cells(stored(db), "paper-overcooked")
             if c.domain_label == label]
    return cells[0].spec["domain"], sorted({c.seed for c in cells}), cells


def section_of(db, **kwargs):
    blocks = report.build(stored(db), load_registry(), load_paper(), load_claims(),
                          db_name="results.db", matrix_files=FILES, **kwargs)
    md = report.render(blocks)[0]
    part = md[md.index(SECTION):]
    return part[:part.index("\n## ", 3)]


def entry_part(section, label):
    start = section.index(f"### paper-overcooked: {label} ")
    end = section.find("\n### ", start + 1)
    return section[start:end if end > 0 else None]


@pytest.mark.slow
def test_a_stored_bench_names_the_episodes_and_code_it_measured(benched):
    db, path, figures = benched
    (bench,) = results.load_observability(stored(db))
    assert (bench.label, bench.protocol, bench.seed, bench.episodes) == ("Cramped-2", "v2", 0, 8)
    assert bench.figures == figures
    domain, _, cells = entry(db, "Cramped-2")
    assert bench.spec == domain and bench.domain_hash == content_hash(domain)
    registry = load_registry()
    (cell,) = [c for c in expand(load_matrix(path, registry), registry)
               if c.domain_label == "Cramped-2" and c.detector == "oracle" and c.seed == 0]
    assert bench.episode_key == cell.episode_key  # the very test episodes of seed 0's cells
    assert bench.code == cells[0].spec["code"]["domain"]
    assert set(bench.code["partners"]) == set(domain["partners"])


@pytest.mark.slow
def test_a_bench_matches_its_entry_only_under_todays_code(benched, monkeypatch):
    db, _, _ = benched
    registry = load_registry()
    benches = results.load_observability(stored(db))
    domain, seeds, _ = entry(db, "Cramped-2")
    assert results.match_observability(benches, registry, domain, seeds).bench == benches[0]

    def problem(spec, seeds=seeds):
        found = results.match_observability(benches, registry, spec, seeds)
        assert found.bench is None
        return found.problem

    assert "horizon 80, today 120" in problem({**domain, "horizon": 120})
    assert "protocol \"v2\", today \"v1\"" in problem({**domain, "protocol": "v1"})
    assert problem(domain, [1]) == \
        "the stored one is stale (seed 0 is not one of the matrix's seeds [1])"
    other, other_seeds, _ = entry(db, "Cramped-1")
    assert problem(other, other_seeds) == "none is stored"
    assert problem({"name": "overcooked", "label": "Cramped-2"}).startswith(
        "today's code does not resolve its domain spec (KeyError")
    legacy = [results.ObservabilityBench(**{**vars(benches[0]), "code": None,
                                            "domain_hash": None, "episode_key": None})]
    found = results.match_observability(legacy, registry, domain, seeds)
    assert found.bench is None and "records no domain hash" in found.problem
    monkeypatch.setattr(obs, "BENCH_VERSION", obs.BENCH_VERSION + 1)
    assert problem(domain) == (f"the stored one is stale (it measured with bench version "
                               f"{obs.BENCH_VERSION - 1}, today {obs.BENCH_VERSION})")
    monkeypatch.setattr(obs, "BENCH_VERSION", obs.BENCH_VERSION - 1)
    monkeypatch.setattr(Reliable, "code_version", Reliable.code_version + 1)
    assert problem(domain) == (f"the stored one is stale (it ran other code: partner reliable "
                               f"code_version {Reliable.code_version - 1}, today "
                               f"{Reliable.code_version})")


@pytest.mark.slow
def test_the_report_shows_the_ceiling_beside_each_methods_detection(benched):
    db, _, figures = benched
    section = section_of(db)
    assert "d ≤ 3, the share of switches visible within 3 steps, is the ceiling" in section
    part = entry_part(section, "Cramped-2")
    assert ("Ours: `regime bench observability --matrix experiments/tiny.yaml --domain "
            "Cramped-2 --seed 0 --episodes 8 --db results.db`") in part
    bench_rows = {r["Transition"]: r for r in grid(part)}
    overall = figures["overall"]
    assert bench_rows["all"]["Episodes"] == "8"
    assert bench_rows["all"]["d ≤ 1"] == f"{100 * overall['diverged_within']['1']:.0f}"
    assert bench_rows["all"]["Jump ±3"] == f"{100 * overall['jump_rule_detection']['3']:.0f}"
    for t in figures["transitions"]:
        row = bench_rows[t["transition"].replace("->", "→")]
        assert row["d ≤ 3"] == f"{100 * t['diverged_within']['3']:.0f}"
        assert row["Acc. w5"] == f"{100 * t['window_accuracy']['5']:.0f}"
    detection = part[part.index("| Transition | Ceiling"):]
    rows = {r["Transition"]: r for r in grid("\n" + detection)}
    table = load_registry().get("table", "transitions")(stored(db), tolerance=3,
                                                        matrix="paper-overcooked")
    (oracle,) = [r for r in table.rows if r["Domain"] == "Cramped-2"]
    columns = {c.name: c for c in table.columns}
    assert set(rows) >= {t["transition"].replace("->", "→") for t in figures["transitions"]}
    for name, row in rows.items():
        key = "Mean" if name == "all" else name.replace("→", "->")
        assert row["oracle"] == report.format_value(oracle[key], columns[key])
    assert rows["all"]["Ceiling (d ≤ 3)"] == bench_rows["all"]["d ≤ 3"]
    missing = entry_part(section, "Cramped-1")
    assert "|" not in missing
    assert ("No observability bench of this entry is shown: none is stored; `regime bench "
            "observability --matrix experiments/tiny.yaml --domain Cramped-1 --seed 0 "
            "--episodes 8 --db results.db` measures it.") in missing


@pytest.mark.slow
def test_the_report_never_shows_a_stale_bench(benched, monkeypatch):
    db, _, _ = benched
    monkeypatch.setattr(Reliable, "code_version", Reliable.code_version + 1)
    part = entry_part(section_of(db), "Cramped-2")
    assert "|" not in part  # neither grid
    assert ("No observability bench of this entry is shown: the stored one is stale (it ran "
            "other code: partner reliable code_version") in part
    assert "Its cells ran other" not in part  # a stale bench never gets that far


def test_without_cells_there_is_no_observability_section():
    blocks = report.build(Store.memory().db, load_registry(), load_paper(), load_claims())
    assert SECTION not in report.render(blocks)[0]
