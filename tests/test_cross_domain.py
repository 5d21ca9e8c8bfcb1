"""Cross-domain cells: per-domain parts carry over only where they mean the same thing, and
freshly initialised heads are refused unless the matrix asks for them."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from regime import DomainInfo
from regime.cli import app
from regime.core.fitting import FitContext
from regime.core.matrix import MatrixError, load_matrix
from regime.core.registry import load_registry
from regime.core.training import PARTS, fresh_parts

REGISTRY = load_registry()
MANISKILL = DomainInfo("arms", 48, "continuous", 4, ("helper", "competitor", "blocker", "passive"),
                       ("s",), {}, 0.05)
SAME_COUNT = DomainInfo("arms-b", 48, "continuous", 4, ("w", "x", "y", "z"), ("s",), {}, 0.05)
KITCHEN = DomainInfo("kitchen", 192, "discrete", 6, ("cooperative", "lazy"), ("s",), {}, 0.2)

CROSS = """\
name: cross
seeds: [0]
episodes_per_seed: 1
horizon: 60
switch_window: [30, 40]
training: {{train_episodes: 3, val_episodes: 2, epochs: 1}}
domains:
  - name: maniskill
  - {{name: overcooked, label: source, evaluate: false, protocol: v1,
     options: {{layout: cramped_room}}}}
detectors:
  - name: no-detect
  - {{name: {name}, label: zero-shot, train_on: source{params}}}
"""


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
    path.write_text(CROSS.format(name="gru", params=""))
    with pytest.raises(MatrixError) as err:
        load_matrix(path, REGISTRY)
    (line,) = err.value.problems
    assert line.startswith(f"{path}:13: detectors[1].train_on: gru trained on overcooked")
    assert "action embedding, action decoder, type head" in line and "fresh_heads" in line
    result = CliRunner().invoke(app, ["validate", str(path)])
    assert result.exit_code == 2 and "Traceback" not in result.output
    path.write_text(CROSS.format(name="gru", params=", params: {fresh_heads: true}"))
    assert load_matrix(path, REGISTRY).detectors[1].params == {"fresh_heads": True}
