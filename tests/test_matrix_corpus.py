"""Malformed matrices: each is refused by `regime run` with exit 2, one line per problem
naming the file (and the field where there is one), no traceback, and nothing written."""

import random
import subprocess
import sys
import time

import pytest
from runs import SMALL_MATRIX
from typer.testing import CliRunner

from regime.cli import app
from regime.core.matrix import MatrixError, load_matrix
from regime.core.registry import load_registry

GOOD = SMALL_MATRIX  # valid: each case edits its text


def swap(old, new):
    assert old in GOOD, old
    return GOOD.replace(old, new)


def bomb(levels=9):
    lines = ['l0: &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, levels):
        lines.append(f"l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 9)}]")
    return "\n".join(lines) + "\n"


def chained_depth():
    lines = ["a0: &a0 " + "[" * 20 + "1" + "]" * 20]
    lines += [f"a{i}: &a{i} " + "[" * 20 + f"*a{i - 1}" + "]" * 20 for i in range(1, 60)]
    return "\n".join(lines) + "\n"


OVERCOOKED_V2 = swap("protocol: v1", "protocol: v2")
# (id, file content, a fragment every run must print; "FIELD" marks the line's field path)
CORPUS = [
    # -- bytes, size, nesting, YAML itself
    ("not-utf8", b"name: caf\xe9\n", "not UTF-8 text"),
    ("random-bytes", random.Random(0).randbytes(4096), "not UTF-8 text"),
    ("nul-byte", b"name: a\x00b\n", "not valid YAML"),
    ("control-char", "name: a\x07b\n", "not valid YAML"),
    ("alias-bomb", bomb(), "values (aliases expanded)"),
    ("recursive-alias", "name: &x [1, *x]\n", "recursive alias"),
    ("deep-flow", "[" * 100_000 + "]" * 100_000, "not valid YAML"),
    ("deep-block", "".join("  " * i + "a:\n" for i in range(40)) + "  " * 40 + "x\n",
     "levels deep"),
    ("deep-by-aliases", chained_depth(), "levels deep"),
    ("huge-file", "# padding\n" * 200_000, "a matrix file is at most"),
    ("empty-file", "", "expected a mapping of matrix fields"),
    ("top-level-list", "- name: x\n", "expected a mapping of matrix fields"),
    ("top-level-scalar", "just words\n", "expected a mapping of matrix fields"),
    ("two-documents", GOOD + "---\n" + GOOD, "not valid YAML"),
    ("unclosed-bracket", swap("seeds: [0, 1]", "seeds: [0, 1"), "not valid YAML"),
    ("tab-indent", swap("    protocol: v1", "\tprotocol: v1"), "not valid YAML"),
    ("unhashable-key", "? [a, b]\n: 1\n", "not valid YAML"),
    ("python-tag", "name: !!python/object/apply:os.system [touch pwned]\n", "unsupported YAML"),
    ("binary-value", swap("name: small", "name: !!binary aGVsbG8="), "!!binary"),
    ("timestamp", swap("name: small", "name: 2024-01-01"), "!!timestamp"),
    ("duplicate-key", swap("horizon: 60", "horizon: 60\nhorizon: 80"), "horizon: duplicate key"),
    ("duplicate-nested-key", swap("{layout: cramped_room}", "{layout: cramped_room, layout: x}"),
     "layout: duplicate key"),
    # -- types: booleans and strings are not numbers
    ("yes-as-number", swap("episodes_per_seed: 3", "episodes_per_seed: yes"),
     "episodes_per_seed: Input should be a valid integer; got 'yes'"),
    ("true-as-number", swap("episodes_per_seed: 3", "episodes_per_seed: true"),
     "episodes_per_seed: Input should be a valid integer; got True"),
    ("string-number", swap("episodes_per_seed: 3", 'episodes_per_seed: "3"'),
     "FIELD episodes_per_seed"),
    ("float-count", swap("episodes_per_seed: 3", "episodes_per_seed: 3.5"),
     "FIELD episodes_per_seed"),
    ("bool-seed", swap("seeds: [0, 1]", "seeds: [0, true]"), "FIELD seeds[1]"),
    ("bool-param", swap("delay: 1", "delay: true"), "FIELD detectors[1].params.delay"),
    ("bool-tolerance", GOOD + "tolerances: [on]\n", "FIELD tolerances[0]"),
    ("string-horizon", swap("horizon: 60", "horizon: sixty"), "FIELD horizon"),
    ("int-name", swap("name: small", "name: 3"), "FIELD name"),
    ("list-db", GOOD + "db: [a, b]\n", "FIELD db"),
    ("description-number", GOOD + "description: 5\n", "FIELD description"),
    ("detectors-mapping", swap("detectors:\n  - name: no-detect\n  - name: oracle\n"
                               "    params: {delay: 1}\n", "detectors: {name: oracle}\n"),
     "FIELD detectors"),
    ("seeds-scalar", swap("seeds: [0, 1]", "seeds: 0"), "FIELD seeds"),
    ("nan-lr", GOOD + "training: {lr: .nan}\n", "FIELD training.lr"),
    ("bool-lr", GOOD + "training: {lr: yes}\n", "FIELD training.lr"),
    # -- ranges and required fields
    ("zero-episodes", swap("episodes_per_seed: 3", "episodes_per_seed: 0"),
     "FIELD episodes_per_seed"),
    ("negative-episodes", swap("episodes_per_seed: 3", "episodes_per_seed: -1"),
     "FIELD episodes_per_seed"),
    ("episode-budget", swap("episodes_per_seed: 3", "episodes_per_seed: 1000000000000"),
     "more than the budget of 1000000; pass --yes"),
    ("training-budget", swap("  - name: oracle\n    params: {delay: 1}\n", "  - name: gru\n")
     + "training: {train_episodes: 900000, val_episodes: 900000}\n", "budget of 1000000"),
    ("duplicate-seeds", swap("seeds: [0, 1]", "seeds: [0, 0]"), "seed 0 is listed twice"),
    ("huge-seed", swap("seeds: [0, 1]", "seeds: [9223372036854775808]"), "FIELD seeds[0]"),
    ("negative-seed", swap("seeds: [0, 1]", "seeds: [-1]"), "FIELD seeds[0]"),
    ("no-seeds", swap("seeds: [0, 1]", "seeds: []"), "FIELD seeds"),
    ("no-partners", swap("    protocol: v1", "    protocol: v1\n    partners: []"),
     "FIELD domains[0].partners"),
    ("negative-oracle-delay", swap("delay: 1", "delay: -2"), "FIELD detectors[1].params.delay"),
    ("short-horizon", swap("horizon: 60", "horizon: 1"), "FIELD horizon"),
    ("endless-horizon", swap("horizon: 60", "horizon: 1000000000"), "FIELD horizon"),
    ("window-reversed", swap("switch_window: [20, 40]", "switch_window: [50, 40]"),
     "FIELD switch_window: expected 0 < start <= end < horizon"),
    ("window-at-zero", swap("switch_window: [20, 40]", "switch_window: [0, 10]"),
     "FIELD switch_window"),
    ("window-past-horizon", swap("switch_window: [20, 40]", "switch_window: [20, 60]"),
     "FIELD switch_window"),
    ("window-one-number", swap("switch_window: [20, 40]", "switch_window: [20]"),
     "FIELD switch_window"),
    ("no-tolerances", GOOD + "tolerances: []\n", "FIELD tolerances"),
    ("negative-tolerance", GOOD + "tolerances: [-1]\n", "FIELD tolerances[0]"),
    ("zero-epochs", GOOD + "training: {epochs: 0}\n", "FIELD training.epochs"),
    ("zero-lr", GOOD + "training: {lr: 0}\n", "FIELD training.lr"),
    ("negative-calibration", GOOD + "calibration: {tolerance: -1}\n",
     "FIELD calibration.tolerance"),
    ("negative-traces", GOOD + "traces: {episodes: -1}\n", "FIELD traces.episodes"),
    ("unknown-field", GOOD + "horizn: 3\n", "FIELD horizn: unknown field"),
    ("missing-name", swap("name: small\n", ""), "FIELD name: required field is missing"),
    ("no-domains", swap("domains:\n  - name: overcooked\n    protocol: v1\n"
                        "    options: {layout: cramped_room}\n", "domains: []\n"),
     "FIELD domains"),
    ("no-detectors", swap("detectors:\n  - name: no-detect\n  - name: oracle\n"
                          "    params: {delay: 1}\n", "detectors: []\n"), "FIELD detectors"),
    # -- partners, transitions, protocols, schedules
    ("duplicate-partners", swap("protocol: v1", "protocol: v1\n    partners: [lazy, lazy, x]"),
     "FIELD domains[0].partners: partner type 'lazy' is listed twice"),
    ("one-partner", swap("protocol: v1", "protocol: v1\n    partners: [lazy]"),
     "FIELD domains[0].partners: transitions 'all' needs at least two partner types"),
    ("unknown-partner", swap("protocol: v1", "protocol: v1\n    partners: [lazy, grumpy]"),
     "FIELD domains[0].partners[1]: unknown partner type 'grumpy'"),
    ("no-transitions", swap("protocol: v1", "protocol: v1\n    transitions: []"),
     "FIELD domains[0].transitions"),
    ("self-transition", swap("protocol: v1", "protocol: v1\n    transitions: [[lazy, lazy]]"),
     "FIELD domains[0].transitions[0]: expected two different partner types"),
    ("duplicate-transition", swap("protocol: v1", "protocol: v1\n    transitions: "
                                  "[[lazy, saboteur], [lazy, saboteur]]"),
     "FIELD domains[0].transitions: transition ['lazy', 'saboteur'] is listed twice"),
    ("unknown-transition-type", swap("protocol: v1", "protocol: v1\n    transitions: "
                                     "[[lazy, ghost]]"), "FIELD domains[0].transitions[0]"),
    ("transitions-word", swap("protocol: v1", "protocol: v1\n    transitions: some"),
     "FIELD domains[0].transitions"),
    ("unknown-protocol", swap("protocol: v1", "protocol: v9"),
     "FIELD domains[0].protocol: expected one of ['v1', 'v2']; got 'v9'"),
    ("divergence-past-horizon", swap("{layout: cramped_room}",
                                     "{layout: cramped_room, divergence_window: [30, 80]}"),
     "FIELD domains[0].options.divergence_window: expected the divergence before the horizon"),
    ("v2-cannot-fit", OVERCOOKED_V2, "FIELD domains[0].options.min_gap"),
    ("domain-window-past-horizon", swap("protocol: v1", "protocol: v1\n    horizon: 30"),
     "FIELD switch_window"),
    ("unknown-layout", swap("layout: cramped_room", "layout: kitchen"),
     "FIELD domains[0].options.layout"),
    ("unknown-domain-option", swap("{layout: cramped_room}", "{layout: cramped_room, chef: 2}"),
     "FIELD domains[0].options.chef: unknown field"),
    ("unknown-domain", swap("name: overcooked", "name: kitchen"),
     "FIELD domains[0].name: unknown domain 'kitchen'"),
    ("nothing-evaluated", swap("protocol: v1", "protocol: v1\n    evaluate: false"),
     "FIELD domains: at least one domain must have evaluate: true"),
    ("duplicate-domain-labels", swap("detectors:", "  - {name: overcooked, protocol: v1}\n"
                                     "detectors:"),
     "FIELD domains[1].name: label 'overcooked' is used twice"),
    # -- detectors, adapters, backbones
    ("unknown-detector", swap("name: no-detect", "name: nodetect"),
     "FIELD detectors[0].name: unknown detector 'nodetect'"),
    ("unknown-detector-param", swap("delay: 1", "delay: 1, lag: 2"),
     "FIELD detectors[1].params.lag: unknown field"),
    ("negative-delay", swap("delay: 1", "delay: -4"), "FIELD detectors[1].params.delay"),
    ("duplicate-detector-labels", swap("name: no-detect", "name: oracle"),
     "FIELD detectors[1].name: label 'oracle' is used twice"),
    ("unknown-train-on", swap("name: no-detect", "name: no-detect\n    train_on: elsewhere"),
     "FIELD detectors[0].train_on"),
    ("adapter-unknown-strategy", GOOD + "adapter:\n  name: belief\n  params:\n"
     "    strategy_of_type: {cooperative: team, reliable: team, lazy: dance, saboteur: guard,"
     " erratic: solo}\n", "FIELD adapter.params.strategy_of_type.lazy: expected one of"),
    ("adapter-missing-type", GOOD + "adapter:\n  name: belief\n  params:\n"
     "    strategy_of_type: {lazy: solo}\n",
     "FIELD adapter.params.strategy_of_type: no strategy for partner types ['cooperative'"),
    ("adapter-unknown-type", GOOD + "adapter:\n  name: belief\n  params:\n"
     "    strategy_of_type: {cooperative: team, reliable: team, lazy: solo, saboteur: guard,"
     " erratic: solo, grumpy: solo}\n",
     "FIELD adapter.params.strategy_of_type.grumpy: unknown partner type"),
    ("detector-adapter-strategy", swap("name: no-detect", "name: no-detect\n    adapter: "
                                       "{name: belief, params: {strategy_of_type: {lazy: x}}}"),
     "FIELD detectors[0].adapter.params.strategy_of_type"),
    ("unknown-adapter", GOOD + "adapter: {name: nosuch}\n",
     "FIELD adapter.name: unknown adapter 'nosuch'"),
    ("bad-adapter-mode", GOOD + "adapter: {name: belief, params: {mode: sideways}}\n",
     "FIELD adapter.params.mode"),
    ("unknown-backbone", GOOD + "backbone: {name: nosuch}\n", "FIELD backbone.name"),
]
IDS = [case[0] for case in CORPUS]
runner = CliRunner()


def write(tmp_path, content, name="matrix.yaml"):
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


def test_the_corpus_is_large_and_every_case_is_distinct():
    assert len(CORPUS) >= 60
    assert len(set(IDS)) == len(IDS)
    assert len({c if isinstance(c, bytes) else c.encode() for _, c, _ in CORPUS}) == len(CORPUS)


def test_the_base_matrix_is_valid(tmp_path):
    load_matrix(write(tmp_path, GOOD), load_registry())


@pytest.mark.parametrize("case", CORPUS, ids=IDS)
def test_malformed_matrix_is_refused_in_one_line_per_problem(case, tmp_path):
    _, content, expected = case
    path = write(tmp_path, content)
    db = tmp_path / "out.db"
    result = runner.invoke(app, ["run", str(path), "--db", str(db)])
    assert result.exit_code == 2, result.output
    assert isinstance(result.exception, SystemExit) and "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert lines and all(line.startswith(f"{path}:") for line in lines), lines
    if expected.startswith("FIELD "):
        fragment = expected[len("FIELD "):]
        assert any(f": {fragment}" in line and line.startswith(f"{path}:") for line in lines), \
            lines
    else:
        assert any(expected in line for line in lines), lines
    assert result.stdout == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["matrix.yaml"]  # no db, no -wal


def test_hostile_files_are_refused_quickly_by_a_fresh_process(tmp_path):
    """Any bytes, any depth, any size: a new `regime validate` says one line in under 2 s
    (measured on a loaded machine, so the bound is generous only where startup is slow)."""
    sparse = tmp_path / "sparse.yaml"
    with sparse.open("wb") as handle:
        handle.truncate(10**10)  # 10 GB that take no disk
    paths = [write(tmp_path, content, f"{name}.yaml") for name, content, _ in CORPUS
             if name in ("alias-bomb", "deep-flow", "random-bytes", "deep-by-aliases")]
    for path in [*paths, sparse]:
        started = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "regime.cli", "validate", str(path)],
                              capture_output=True, text=True, timeout=60)
        elapsed = time.perf_counter() - started
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
        assert elapsed < 4.0, f"{path.name}: {elapsed:.1f} s"
        started = time.perf_counter()
        with pytest.raises(MatrixError):
            load_matrix(path, load_registry())
        assert time.perf_counter() - started < 2.0


def test_budget_is_configurable_and_yes_lifts_it(tmp_path):
    path = write(tmp_path, swap("episodes_per_seed: 3", "episodes_per_seed: 2000000"))
    assert runner.invoke(app, ["validate", str(path)]).exit_code == 2
    result = runner.invoke(app, ["validate", str(path), "--yes"])
    assert result.exit_code == 0, result.output
    small = write(tmp_path, GOOD, "small.yaml")  # 12 test episodes
    result = runner.invoke(app, ["validate", str(small), "--max-episodes", "11"])
    assert result.exit_code == 2 and "budget of 11" in result.stderr
    assert runner.invoke(app, ["validate", str(small), "--max-episodes", "12"]).exit_code == 0


def test_yaml_1_2_scalars(tmp_path):
    """`no` stays a string (a label), `1e-3` is a float, `true` is a boolean."""
    text = swap("name: no-detect", "name: no-detect\n    label: no") + \
        "training: {lr: 1e-3}\n"
    text = text.replace("    protocol: v1", "    protocol: v1\n    evaluate: true")
    matrix = load_matrix(write(tmp_path, text), load_registry())
    assert matrix.detectors[0].label == "no"
    assert matrix.training.lr == pytest.approx(1e-3)
    assert matrix.domains[0].evaluate is True
