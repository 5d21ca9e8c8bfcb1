"""The matrix-set hook (`regime_register_matrices`): plugins name sets of matrix files; the
bench commands given no MATRICES read the default set, and core names none of them."""

import json
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from regime import hookimpl
from regime.cli import app, matrix_set
from regime.core.registry import load_registry

runner = CliRunner()
EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
PAPER = ["paper-main", "paper-extended", "paper-overcooked", "paper-ablation"]
TINY = """\
name: tiny
seeds: [0]
episodes_per_seed: 2
horizon: 60
switch_window: [30, 40]
training: {train_episodes: 3, val_episodes: 2, epochs: 1}
domains:
  - {name: overcooked, protocol: v1, options: {layout: cramped_room}}
detectors:
  - name: no-detect
"""


class Sets:
    """A third-party plugin registering a default set and a lazy one."""

    def __init__(self, files):
        self.files = files

    @hookimpl
    def regime_register_matrices(self, register):
        register("mine", self.files, default=True)
        register("lazy", "regime_lazy_sets:FILES")


def test_the_paper_plugin_registers_its_matrices_and_makes_the_full_set_the_default():
    registry = load_registry()
    assert registry.default("matrix-set") == "paper"
    assert matrix_set(registry) == [EXPERIMENTS / f"{n}.yaml" for n in PAPER]
    reduced = matrix_set(registry, "paper-reduced")
    assert reduced == [EXPERIMENTS / "reduced" / f"{n}-r.yaml" for n in PAPER]
    assert all(p.is_file() for p in matrix_set(registry) + reduced)
    rows = {(r["kind"], r["name"]): r for r in registry.rows()}
    assert rows["matrix-set", "paper"]["plugin"] == "paper"
    assert rows["matrix-set", "paper"]["default"] is True
    assert "paper-main-r.yaml" in rows["matrix-set", "paper-reduced"]["target"]


def test_a_third_party_default_set_is_what_the_resolution_returns(tmp_path, monkeypatch,
                                                                   fake_dist):
    files = [tmp_path / "a.yaml", tmp_path / "b.yaml"]
    fake_dist("regime-lazy-sets", {"regime_lazy_sets": f"FILES = [{str(files[0])!r}]\n"}, {})
    monkeypatch.setenv("REGIME_DISABLE_PLUGINS", "paper")
    registry = load_registry(extra_plugins=[("sets", Sets(files))])
    assert matrix_set(registry) == files
    assert matrix_set(registry, "lazy") == files[:1]  # imported when first used
    with pytest.raises(typer.Exit):  # an unknown set is a one-line error
        matrix_set(registry, "paper")


def test_a_second_default_set_is_a_problem_naming_both(tmp_path):
    registry = load_registry(extra_plugins=[("sets", Sets([tmp_path / "a.yaml"]))])
    message = "2 plugins register a default matrix-set: mine (sets), paper (regime)"
    assert message in registry.problems()
    assert matrix_set(registry, "paper")[0].name == "paper-main.yaml"  # named: still fine


@pytest.mark.parametrize("target", [[], [1, 2], "experiments/a.yaml", {"a": 1}])
def test_a_set_that_is_no_list_of_paths_is_an_error_in_its_status(target):
    class Bad:
        @hookimpl
        def regime_register_matrices(self, register):
            register("bad", target)

    registry = load_registry(entry_points=[], extra_plugins=[("bad", Bad())])
    component = registry.component("matrix-set", "bad")
    registry.check_all()  # a string is a lazy target: checked when loaded
    assert component.status.startswith("error"), component.status


def test_a_bench_command_reads_a_third_party_default_set(tmp_path, fake_dist, monkeypatch):
    """Installed as a distribution (the same door as the built-ins), with the paper plugin
    left out, its default set is what `regime bench cost` and `bench store` project."""
    matrix = tmp_path / "tiny.yaml"
    matrix.write_text(TINY)
    fake_dist("regime-tiny", {"regime_tiny": f"""
        from regime import hookimpl


        @hookimpl
        def regime_register_matrices(register):
            register("tiny", [{str(matrix)!r}], default=True)
        """}, {"tiny": "regime_tiny"})
    monkeypatch.setenv("REGIME_DISABLE_PLUGINS", "paper")
    db = tmp_path / "r.db"
    assert runner.invoke(app, ["run", str(matrix), "--db", str(db)]).exit_code == 0
    result = runner.invoke(app, ["bench", "cost", "--db", str(db), "--format", "json"])
    assert result.exit_code == 0, result.output
    assert [r["matrices"] for r in json.loads(result.stdout)] == ["tiny.yaml", "all"]
    result = runner.invoke(app, ["bench", "store", "--db", str(db), "--format", "json"])
    assert '"matrix": "tiny.yaml"' in result.stdout
    result = runner.invoke(app, ["bench", "cost", str(matrix), "--matrix-set", "tiny"])
    assert result.exit_code == 2 and result.stderr.strip() == (
        "--matrix-set: chooses the matrices; expected no MATRICES with it")
    result = runner.invoke(app, ["bench", "cost", "--db", str(db), "--matrix-set", "paper"])
    assert result.exit_code == 2
    assert result.stderr.strip() == "--matrix-set: unknown matrix-set 'paper'; known: tiny"


def test_without_a_default_set_a_bench_command_says_so(monkeypatch):
    monkeypatch.setenv("REGIME_DISABLE_PLUGINS", "paper")
    result = runner.invoke(app, ["bench", "matrix"])
    assert result.exit_code == 2
    assert result.stderr.strip() == (
        "--matrix-set: no default matrix-set is registered (known: none)")
