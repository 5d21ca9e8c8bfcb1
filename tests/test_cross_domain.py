"""Cross-domain cells: per-domain parts carry over only where they mean the same thing,
freshly initialised heads are refused unless the matrix asks for them, and such a cell trains
on one domain and runs on another."""

from __future__ import annotations

import json

import pytest
import sqlite_utils
from typer.testing import CliRunner

from regime import DomainInfo
from regime.cli import app
from regime.core.fitting import FitContext
from regime.core.matrix import MatrixError, load_matrix
from regime.core.registry import load_registry
from regime.core.runner import run_matrix
from regime.core.training import PARTS, fresh_parts

REGISTRY = load_registry()
MANISKILL = DomainInfo("arms", 48, "continuous", 4, ("helper", "competitor", "blocker", "passive"),
                       ("s",), {}, 0.05)
SAME_COUNT = DomainInfo("arms-b", 48, "continuous", 4, ("w", "x", "y", "z"), ("s",), {}, 0.05)
KITCHEN = DomainInfo("kitchen", 192, "discrete", 6, ("cooperative", "lazy"), ("s",), {}, 0.2)

CROSS_DOMAINS = """\
name: cross
seeds: [0]
episodes_per_seed: 1
horizon: 60
switch_window: [30, 40]
training: {train_episodes: 3, val_episodes: 2, epochs: 1}
domains:
  - name: maniskill
  - {name: overcooked, label: source, evaluate: false, protocol: v1,
     options: {layout: cramped_room}}
detectors:
"""


def cross(*detectors: str) -> str:
    """A matrix evaluated on ManiSkill whose detectors may train on Overcooked (`source`)."""
    return CROSS_DOMAINS + "".join(f"  - {entry}\n" for entry in detectors)


def test_parts_carry_over_only_with_the_same_meaning():
    assert fresh_parts(MANISKILL, MANISKILL) == []
    # four types of other names: the type head's rows would mean other types
    assert fresh_parts(MANISKILL, SAME_COUNT) == ["type head"]
    assert fresh_parts(KITCHEN, MANISKILL) == list(PARTS)


def test_fresh_heads_are_refused_unless_asked_for(tmp_path):
    cls = REGISTRY.get("detector", "gru")
    backbone = REGISTRY.get("backbone", "state-mlp")(None, KITCHEN)
    fit = FitContext(0, {"window": 50}, backbone, tmp_path, KITCHEN)
    with pytest.raises(ValueError, match="fresh_heads: true"):
        cls(cls.Config(hidden=8), MANISKILL).init_untrained(fit)
    det = cls(cls.Config(hidden=8, fresh_heads=True), MANISKILL)
    det.init_untrained(fit)
    assert set(det.model.io.domains) == {"kitchen", "arms"}


def test_btom_refuses_other_partner_types_whatever_the_flag():
    cls = REGISTRY.get("detector", "btom")
    problem = cls.transfer_problem(cls.Config(fresh_heads=True), KITCHEN, MANISKILL)
    assert problem is not None and "per-type models" in problem


def test_matrix_validation_names_the_refused_cell_in_one_line(tmp_path):
    path = tmp_path / "cross.yaml"
    path.write_text(cross("name: no-detect", "{name: gru, label: zero-shot, train_on: source}"))
    with pytest.raises(MatrixError) as err:
        load_matrix(path, REGISTRY)
    (line,) = err.value.problems
    assert line.startswith(f"{path}:13: detectors[1].train_on: gru trained on overcooked")
    assert "action embedding, action decoder, type head" in line and "fresh_heads" in line
    result = CliRunner().invoke(app, ["validate", str(path)])
    assert result.exit_code == 2 and "Traceback" not in result.output
    path.write_text(cross("name: no-detect", "{name: gru, label: zero-shot, train_on: source, "
                          "params: {fresh_heads: true}}"))
    assert load_matrix(path, REGISTRY).detectors[1].params == {"fresh_heads": True}


def test_cross_domain_cell_trains_on_one_domain_and_runs_on_another(tmp_path):
    matrix = tmp_path / "cross.yaml"
    matrix.write_text(cross("{name: gru, label: zero-shot, train_on: source, "
                            "params: {fresh_heads: true}}"))
    db = tmp_path / "cross.db"
    summary = run_matrix(matrix, db, workers=1)
    assert summary.episodes_run == 1
    (cell,) = sqlite_utils.Database(db)["cells"].rows
    assert cell["domain"] == "maniskill" and cell["threshold"] is not None
    info = json.loads(cell["fit_info"])
    assert info["train_key"].startswith("overcooked-train-")
