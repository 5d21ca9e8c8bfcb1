"""`--set PATH=VALUE`: a matrix file's values changed on the command line, before validation,
so an override is judged exactly as the edited file would be; its problems are one line
naming the `--set`; a run records its overrides and the matrix they produced; cells stay
content-addressed, so an override that changes nothing changes no cell."""

from __future__ import annotations

import json

import pytest
import sqlite_utils
from oneline import one_line_error
from runs import SMALL_MATRIX
from typer.testing import CliRunner

from regime.cli import app
from regime.core.matrix import expand, load_matrix, read_yaml
from regime.core.registry import load_registry
from regime.core.results import memberships

REGISTRY = load_registry()
TINY = SMALL_MATRIX.replace("seeds: [0, 1]", "seeds: [0]").replace("episodes_per_seed: 3",
                                                                    "episodes_per_seed: 2")


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture
def matrix(tmp_path):
    path = tmp_path / "small.yaml"
    path.write_text(SMALL_MATRIX)
    return path


def test_paths_labels_indices_and_yaml_values(matrix):
    spec = load_matrix(matrix, REGISTRY, overrides=[
        "seeds=[3, 4]",  # a list
        "detectors[oracle].params.delay=2",  # an entry by its name (it has no label)
        "detectors[0].label=silent",  # by index; later overrides see the new label
        "detectors[silent].train_on=null",
        "domains[overcooked].horizon=80",  # an int
        "training.lr=1e-4",  # a float (YAML 1.2), under a key the file does not have
        "description=yes",  # YAML 1.2: a string, not a boolean
        "domains[0].evaluate=true",  # a boolean
        "detectors[1].label=Oracle (delay 2)",  # text with spaces
    ])
    assert spec.seeds == [3, 4]
    assert [(d.key, d.params) for d in spec.detectors] == [
        ("silent", {}), ("Oracle (delay 2)", {"delay": 2})]
    assert spec.domains[0].horizon == 80 and spec.domains[0].evaluate is True
    assert spec.training.lr == 1e-4 and isinstance(spec.training.lr, float)
    assert spec.training.epochs == 50  # the rest of the created mapping: defaults
    assert spec.description == "yes"
    # applied in order: the last override of a path wins
    assert load_matrix(matrix, REGISTRY, overrides=["horizon=80", "horizon=90"]).horizon == 90


@pytest.mark.parametrize(("override", "expected"), [
    ("detectors[nope].params.delay=2", "small.yaml: --set detectors[nope].params.delay=2: no "
     "entry of detectors is labelled 'nope' (an entry's label, else its name: no-detect, "
     "oracle); or address it as detectors[INDEX]"),
    ("detectors[5].params.delay=2", "--set detectors[5].params.delay=2: detectors has 2 "
     "entries; there is no detectors[5]"),
    ("horizon.steps=5", "--set horizon.steps=5: horizon holds 60; .steps needs a mapping"),
    ("seeds.first=5", "--set seeds.first=5: seeds holds a list of 2; .first needs a mapping"),
    ("domains[overcooked].options[0]=x", "--set domains[overcooked].options[0]=x: "
     "domains[0].options holds a mapping; [0] needs a list"),
    ("seeds", "--set: expected PATH=VALUE (e.g. training.epochs=5); got 'seeds'"),
    ("training..epochs=5", "--set training..epochs=5: 'training..epochs' is not a path"),
    ("seeds=[0,", "--set seeds=[0,: not valid YAML"),
    # values are judged by the schema, and the line names the --set, not a line of the file
    ("training.epochs=0", "small.yaml: --set training.epochs=0: training.epochs: Input should "
     "be greater than or equal to 1; got 0"),
    ("training.epoch=5", "small.yaml: --set training.epoch=5: training.epoch: unknown field"),
    ("detectors[oracle].params.delay=-1", "small.yaml: --set detectors[oracle].params.delay=-1: "
     "detectors[1].params.delay: Input should be greater than or equal to 0; got -1"),
    ("seeds=[0, 0]", "small.yaml: --set seeds=[0, 0]: seeds: seed 0 is listed twice"),
])
def test_each_problem_is_one_line_exit_2_and_nothing_written(matrix, override, expected):
    db = matrix.parent / "out.db"
    line = one_line_error(invoke("run", matrix, "--db", db, "--set", override))
    assert expected in line
    assert not db.exists()
    assert one_line_error(invoke("validate", matrix, "--set", override)) == line


def test_bench_commands_take_set(matrix):
    override = "detectors[nope].params.delay=2"
    for args in (["bench", "matrix", matrix], ["bench", "diagnose", matrix, "--detector", "gru"],
                 ["bench", "sweep", matrix, "--detector", "oracle", "--grid", "delay=1,2"]):
        assert "--set detectors[nope]" in one_line_error(invoke(*args, "--set", override))


def test_validate_print_shows_the_matrix_the_overrides_make(matrix, tmp_path):
    overrides = ["seeds=[0]", "detectors[oracle].params.delay=2", "training.epochs=5",
                 "description=1e-3 is text here"]
    result = invoke("validate", matrix, *[a for o in overrides for a in ("--set", o)], "--print")
    assert result.exit_code == 0, result.output
    assert result.stdout.startswith(f"# {matrix}: ok, 2 cells, 6 test episodes\n")
    printed = tmp_path / "printed.yaml"
    printed.write_text(result.stdout)
    expected, _ = read_yaml(matrix)
    expected |= {"seeds": [0], "training": {"epochs": 5}, "description": "1e-3 is text here"}
    expected["detectors"][1]["params"]["delay"] = 2
    found = read_yaml(printed)[0]
    assert found["name"].startswith("small+set-")  # a variant: a matrix of its own
    expected["name"] = found["name"]
    assert found == expected and list(found) == list(expected)  # the file's key order
    assert [c.hash for c in expand(load_matrix(printed, REGISTRY), REGISTRY)] == \
        [c.hash for c in expand(load_matrix(matrix, REGISTRY, overrides=overrides), REGISTRY)]


def test_runs_record_overrides_and_cells_stay_apart_by_identity(tmp_path):
    """An override that changes the matrix makes a variant named by what it changes
    (NAME+set-HASH), so it never supersedes the file's cells; cells are shared by content
    hash wherever the configuration is the same, and an override that changes nothing keeps
    the file's name and cells."""
    path, db = tmp_path / "tiny.yaml", tmp_path / "r.db"
    path.write_text(TINY)

    def run(*overrides):
        result = invoke("run", path, "--db", db, *[a for o in overrides for a in ("--set", o)])
        assert result.exit_code == 0, result.output
        rows = sqlite_utils.Database(db)
        run_id = max(r["id"] for r in rows["runs"].rows)
        cells = {r["cell_hash"] for r in rows["run_cells"].rows_where("run_id = ?", [run_id])}
        return rows["runs"].get(run_id), cells, result.stdout

    _, base, _ = run()
    changed_run, changed, _ = run("detectors[oracle].params.delay=2")
    same_run, same, out = run("detectors[oracle].params.delay=1", "seeds=[0]")
    assert len(base) == 2 and len(base & changed) == 1  # no-detect's cell is shared
    assert same == base and "0 episodes run" in out  # the file's values: the file's cells
    assert json.loads(changed_run["overrides_json"]) == ["detectors[oracle].params.delay=2"]
    assert json.loads(changed_run["matrix_json"])["detectors"][1]["params"] == {"delay": 2}
    assert json.loads(same_run["overrides_json"]) == ["detectors[oracle].params.delay=1",
                                                      "seeds=[0]"]
    names = [r["matrix"] for r in sqlite_utils.Database(db)["runs"].rows]
    assert names[0] == names[2] == "small" and names[1].startswith("small+set-")
    assert names[1] == changed_run["matrix"]
    # the variant's run did not supersede the file's cells: they are still current
    current = {m.cell_hash for m in memberships(sqlite_utils.Database(db))}
    assert current == base | changed
