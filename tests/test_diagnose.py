"""`regime bench diagnose`: variants fitted through the runner's own path, reported on
training and validation episodes only (real Overcooked episodes, tiny models)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from regime.cli import app
from regime.core.dataset import cache_dir
from regime.core.runner import run_matrix

MATRIX = """\
name: diagnose
seeds: [0]
episodes_per_seed: 1
horizon: 60
switch_window: [20, 40]
training: {train_episodes: 6, val_episodes: 4, epochs: 2, batch_size: 8, window: 20}
calibration: {tolerance: 3}
domains:
  - {name: overcooked, label: kitchen, protocol: v1, options: {layout: cramped_room}}
detectors:
  - {name: ua-tom, params: {d_model: 16, heads: 2}}
  - {name: gru, params: {hidden: 8}}
  - name: oracle
"""
PATHWAYS = ["prediction_error", "causal_attention", "selective_ssm", "contrastive_memory",
            "integration_layer"]


@pytest.fixture(scope="module")
def matrix(tmp_path_factory):
    path = tmp_path_factory.mktemp("diagnose") / "diagnose.yaml"
    path.write_text(MATRIX)
    return path


def invoke(*args):
    return CliRunner().invoke(app, ["bench", "diagnose", *map(str, args)])


def test_variants_curves_and_calibration_on_validation_only(matrix, tmp_path, monkeypatch):
    monkeypatch.setenv("REGIME_CACHE", str(tmp_path))  # see exactly what diagnose makes
    result = invoke(matrix, "--detector", "ua-tom", "--detector", "gru", "--pos-weight", "2",
                    "--format", "json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    labels = [r["variant"] for r in out["variants"]]
    assert labels == ["ua-tom", "ua-tom switch_pos_weight=2",
                      *[f"ua-tom -{p}" for p in PATHWAYS], "ua-tom train_on=episodes",
                      "ua-tom select=best-val", "gru", "gru switch_pos_weight=2",
                      "gru train_on=episodes", "gru select=best-val"]
    rows = {r["variant"]: r for r in out["variants"]}
    assert rows["ua-tom switch_pos_weight=2"]["pos_weight"] == 2.0
    assert rows["ua-tom"]["pos_weight"] > 2.0  # balanced: n_neg / n_pos
    for row in out["variants"]:
        assert row["epochs"] == 2
        assert 0 <= row["area"] <= 1 and 0 <= row["threshold_quantile"] <= 1
        assert row["detected"] + row["late"] + row["missed"] == pytest.approx(1.0)
    terms = {(r["variant"], r["term"]) for r in out["curves"]}
    assert {t for v, t in terms if v == "ua-tom"} == {"act", "type", "switch", "proto",
                                                      "multiscale", "total"}
    assert {t for v, t in terms if v == "ua-tom -prediction_error"} == {
        "act", "type", "switch", "proto", "total"}  # no error pathway: no multi-scale term
    assert all(r["train"] is not None and r["val"] is not None for r in out["curves"]
               if r["term"] != "proto")
    assert len([r for r in out["reliability"] if r["variant"] == "gru"]) == 10
    assert sum(r["steps"] for r in out["reliability"] if r["variant"] == "gru") == 4 * 59
    profile = {(r["variant"], r["series"]): r for r in out["profile"]}
    assert {s for v, s in profile if v == "gru"} == {"switch_prob"}
    assert {"switch_prob", "pred_error", "delta", "gate"} <= {s for v, s in profile
                                                            if v == "ua-tom"}
    assert set(profile[("ua-tom", "pred_error")]) == {"variant", "series", "far",
                                                     *map(str, range(-5, 16))}
    made = [p.name for p in (cache_dir() / "datasets").iterdir()]
    assert any("-val-" in n for n in made)
    assert not any("-test-" in n or "-open-" in n for n in made)


def test_fits_are_the_runners(matrix, tmp_path, monkeypatch):
    """The matrix configuration's checkpoint is the one `regime run` of the matrix loads."""
    monkeypatch.setenv("REGIME_CACHE", str(tmp_path))
    assert invoke(matrix, "--detector", "gru", "--vary", "none").exit_code == 0
    checkpoints = sorted((cache_dir() / "checkpoints").glob("gru-*.pt"))
    assert len(checkpoints) == 1
    written = checkpoints[0].stat().st_mtime_ns
    run_matrix(matrix, tmp_path / "r.db", workers=1)
    assert sorted((cache_dir() / "checkpoints").glob("gru-*.pt")) == checkpoints
    assert checkpoints[0].stat().st_mtime_ns == written


@pytest.mark.parametrize(("args", "message"), [
    (["--detector", "oracle"], "--detector oracle: expected a learned detector"),
    (["--detector", "gru", "--vary", "sizes"], "--vary: expected pos-weight, pathways, "
                                               "train-on, select or none; got 'sizes'"),
    (["--detector", "gru", "--domain", "nope"], "--domain: expected one of ['kitchen']"),
    (["--detector", "gru", "--pos-weight", "0"], "--pos-weight: expected a weight > 0"),
])
def test_input_errors_are_one_line(matrix, args, message):
    result = invoke(matrix, *args)
    assert result.exit_code == 2
    assert message in result.output and "Traceback" not in result.output
