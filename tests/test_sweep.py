"""`regime bench sweep`: hyper-parameters chosen on validation episodes only (real Overcooked
episodes, a tiny BOCPD)."""

from __future__ import annotations

import json

import pytest
from oneline import one_line_error
from typer.testing import CliRunner

from regime.cli import app
from regime.core.dataset import cache_dir

MATRIX = """\
name: sweep
seeds: [0]
episodes_per_seed: 1
horizon: 60
switch_window: [20, 40]
training: {train_episodes: 6, val_episodes: 4, epochs: 1, batch_size: 8, window: 20}
calibration: {tolerance: 3}
domains:
  - {name: overcooked, label: kitchen, protocol: v1, options: {layout: cramped_room}}
detectors:
  - {name: bocpd, params: {hidden: 16}}
"""


@pytest.fixture(scope="module")
def matrix(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweep") / "sweep.yaml"
    path.write_text(MATRIX)
    return path


def invoke(*args):
    return CliRunner().invoke(app, ["bench", "sweep", *map(str, args)])


def test_sweep_selects_on_validation_and_never_makes_test_episodes(matrix, tmp_path,
                                                                    monkeypatch):
    monkeypatch.setenv("REGIME_CACHE", str(tmp_path))  # see exactly what this sweep makes
    result = invoke(matrix, "--detector", "bocpd", "--grid", "short_run=2,3",
                    "--grid", "transform=none,log", "--format", "json")
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert [(r["short_run"], r["transform"]) for r in rows] == [
        (2, "none"), (2, "log"), (3, "none"), (3, "log")]
    (best,) = [r for r in rows if r["selected"]]
    assert best["val_f1"] == max(r["val_f1"] for r in rows)
    assert all(0 <= r["val_f1"] <= 1 and "val_detect_pm3" in r for r in rows)
    made = [p.name for p in (cache_dir() / "datasets").iterdir()]
    assert any("-val-" in n for n in made) and not any("-test-" in n for n in made)


@pytest.mark.parametrize(("args", "message"), [
    (["--grid", "short_run=0"], "--grid short_run=0: "),
    (["--grid", "short_run"], "--grid: expected PARAM=V1,V2,...; got 'short_run'"),
    (["--grid", "short_run=2", "--domain", "nope"], "--domain: expected one of ['kitchen']"),
])
def test_sweep_input_errors_are_one_line(matrix, args, message):
    assert one_line_error(invoke(matrix, "--detector", "bocpd", *args)).startswith(message)
