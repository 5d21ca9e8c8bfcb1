"""Where a run's time goes (core/profile.py) and the projection priced from a sample run
(core/benchmarks/cost.py: sampled_prices), on real runs of a small Overcooked matrix with a learned
detector; the checkpoint cache sharing fits that the projection counts once."""

import json
import os
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from regime.cli import app
from regime.core import profile
from regime.core.benchmarks import speed as bench
from regime.core.benchmarks.cost import Shared, estimate, fit_key, sampled_prices
from regime.core.matrix import expand, load_matrix
from regime.core.registry import load_registry
from regime.core.runner import run_matrix

REGISTRY = load_registry()
MATRIX = """\
name: {name}
seeds: [0]
episodes_per_seed: 4
horizon: 60
switch_window: [40, 50]
traces: {{episodes: 1}}
training: {{train_episodes: 8, val_episodes: 4, epochs: {epochs}}}
domains:
  - {{name: overcooked, label: kitchen, protocol: v1, options: {{layout: cramped_room}}}}
detectors:
  - name: no-detect
  - name: gru
    params: {{hidden: 16, layers: 1}}
"""


def write(tmp_path, name="prof", epochs=3, extra=""):
    path = tmp_path / f"{name}.yaml"
    path.write_text(MATRIX.format(name=name, epochs=epochs) + extra)
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("profile")
    path = write(tmp)
    return path, run_matrix(path, tmp / "p.db", workers=1)


def test_every_task_is_timed_with_its_fit_stages(run):
    _, summary = run
    stages = [t.stage for t in summary.timings]
    assert stages.count("dataset") == 2 and stages.count("prepare") == 2
    assert stages.count("episode") == 8
    for t in summary.timings:
        assert t.ended >= t.started and t.cpu_s >= 0 and t.worker
    episodes = [t for t in summary.timings if t.stage == "episode"]
    assert {t.steps for t in episodes} == {60}
    datasets = [t for t in summary.timings if t.stage == "dataset"]
    assert sorted(t.steps for t in datasets) == [4 * 60, 8 * 60] and not any(
        t.cached for t in datasets)
    (gru,) = [t for t in summary.timings if t.stage == "prepare" and t.detector == "gru"]
    fit = gru.fit["stages"]
    assert list(fit) == ["backbone state-mlp", "train gru"]  # in the order they ran
    assert fit["backbone state-mlp"]["epochs"] == 10 and fit["train gru"]["epochs"] == 3
    assert 0 < fit["train gru"]["epoch_s"] <= fit["train gru"]["s"]
    assert gru.fit["calibration_s"] > 0 and not gru.cached
    rows = profile.stage_rows(summary.timings, {"kitchen": 1000.0})
    by = {(r["stage"], r["detector"]): r for r in rows}
    assert by[("episodes", "gru")]["steps"] == 4 * 60
    cpu = sum(t.cpu_s for t in episodes if t.detector == "gru")
    assert by[("episodes", "gru")]["floor_pct"] == pytest.approx(100 * 240 / 1000 / cpu, abs=0.1)
    assert by[("fit", "gru")]["epochs"] == 3 and ("calibration", "gru") in by
    assert ("fit overhead", "no-detect") not in by  # nothing to fit
    use = profile.utilisation(summary.timings, 1)
    assert 0 < use["busy_pct"] <= 100.5


def test_sampled_prices_reproduce_the_sample_they_came_from(run):
    """Projected on the very matrix that was sampled, the estimate gives back the measured
    CPU seconds of each stage (medians and steady epochs: within a loose margin)."""
    path, summary = run
    matrix = load_matrix(path, REGISTRY)
    cells = expand(matrix, REGISTRY)
    prices = sampled_prices(summary.timings, cells)
    cost = estimate(matrix, REGISTRY, prices, workers=[1, 2])
    measured = {stage: sum(t.cpu_s for t in summary.timings if t.stage == stage)
                for stage in ("episode", "dataset")}
    assert cost["test_s"] == pytest.approx(measured["episode"], rel=0.5)
    setup = sum(t.setup_s for t in summary.timings if t.stage == "dataset")
    assert cost["data_s"] == pytest.approx(measured["dataset"] - setup, rel=0.05)
    (gru,) = [t for t in summary.timings if t.stage == "prepare" and t.detector == "gru"]
    train = gru.fit["stages"]["train gru"]["s"]
    assert cost["train_s"] == pytest.approx(train, rel=0.05)  # setup + 3 steady epochs
    assert cost["calibration_s"] == pytest.approx(gru.fit["calibration_s"], rel=0.05)
    assert cost["guessed"] == [] and cost["test_steps"] == 8 * 60
    assert cost["wall_s"][2] < cost["wall_s"][1]
    assert cost["wall_s"][1] == pytest.approx(cost["test_s"] + cost["data_s"] + cost["fit_s"])


def test_a_shared_fit_is_one_checkpoint_and_the_projection_counts_it_once(run, tmp_path):
    """Another matrix whose cells differ (another adapter: the ablation's open loop) but
    whose learned cell has the same fit key loads the checkpoint the first run trained (its
    fit reports no stage); one with other epochs trains anew."""
    path, _ = run
    other = write(tmp_path, "other", extra="adapter: {name: fixed}\n")
    same = run_matrix(other, tmp_path / "o.db", workers=1)
    (gru,) = [t for t in same.timings if t.stage == "prepare" and t.detector == "gru"]
    assert gru.fit["stages"] == {} and gru.cached
    assert all(t.cached for t in same.timings if t.stage == "dataset")
    longer = write(tmp_path, "longer", epochs=4)
    again = run_matrix(longer, tmp_path / "l.db", workers=1)
    (gru,) = [t for t in again.timings if t.stage == "prepare" and t.detector == "gru"]
    assert gru.fit["stages"]["train gru"]["epochs"] == 4
    a, b, c = (load_matrix(p, REGISTRY) for p in (path, other, longer))
    keys = [{fit_key(x) for x in expand(m, REGISTRY)} - {None} for m in (a, b, c)]
    assert keys[0] == keys[1] and not keys[0] & keys[2]
    prices = sampled_prices(run[1].timings, expand(a, REGISTRY))
    shared = Shared()
    first = estimate(a, REGISTRY, prices, shared=shared)
    second = estimate(b, REGISTRY, prices, shared=shared)
    assert second["shared_fits"] == 1 and second["train_s"] == 0 and second["data_s"] == 0
    assert second["calibration_s"] == pytest.approx(first["calibration_s"])  # per cell
    assert second["test_s"] == pytest.approx(first["test_s"])  # other cells: other hashes


def test_bench_matrix_projects_from_a_sample(tmp_path):
    path = write(tmp_path, "full", epochs=5)
    result = CliRunner().invoke(app, ["bench", "matrix", str(path), "--episodes", "2",
                                      "--train", "4", "--val", "2", "--epochs", "2",
                                      "--project", "1", "--project", "2", "--format", "json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout[result.stdout.index("{"):])
    (row,) = out["projection"]
    assert row["matrices"] == "full.yaml" and row["unmeasured"] == ""
    assert row["wall_h_2w"] < row["wall_h_1w"] and row["floor_h"] > 0
    assert {r["detector"] for r in out["by_detector"]} == {"gru", "no-detect"}
    sample = bench.sample_matrix(load_matrix(path, REGISTRY), 2, 4, 2, 2)
    assert sample.seeds == [0] and sample.training.epochs == 2 and sample.name == "full-sample"


def test_progress_off_a_terminal_is_periodic_plain_lines(tmp_path):
    path = write(tmp_path, "lines")
    env = {**os.environ, "REGIME_PROGRESS_EVERY": "0.2"}
    proc = subprocess.run([sys.executable, "-m", "regime.cli", "run", str(path), "--db",
                           str(tmp_path / "lines.db"), "--profile"],
                          capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith("[")]
    assert len(lines) >= 2, proc.stderr  # periodic, and a last one at the end
    assert "datasets 2/2" in lines[-1] and "episodes 8/8" in lines[-1]
    assert "\x1b" not in proc.stderr  # no terminal control codes in a log
    assert "floor_pct" in proc.stdout and "workers busy" in proc.stdout
    bad = subprocess.run([sys.executable, "-m", "regime.cli", "run", str(path), "--db",
                          str(tmp_path / "bad.db")], capture_output=True, text=True,
                         env={**env, "REGIME_PROGRESS_EVERY": "soon"}, timeout=120)
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0
    assert "REGIME_PROGRESS_EVERY" in bad.stderr and not (tmp_path / "bad.db").exists()


LONGER = """\
name: longer-episodes
seeds: [0]
episodes_per_seed: 2
horizon: 90
switch_window: [40, 50]
training: {train_episodes: 8, val_episodes: 4, epochs: 3}
domains:
  - {name: overcooked, label: kitchen, horizon: 60, evaluate: false, protocol: v1,
     options: {layout: cramped_room}}
  - {name: overcooked, label: kitchen-90, protocol: v1, options: {layout: cramped_room}}
detectors:
  - {name: gru, params: {hidden: 16, layers: 1}, train_on: kitchen}
"""


def test_longer_episodes_can_reuse_the_shorter_protocols_fit(run, tmp_path):
    """A matrix evaluated on longer episodes of the same domain that trains on another
    matrix's entry (paper-extended on paper-main's 200-step data) reads that matrix's
    datasets and checkpoint: no dataset generated, no fit, no evaluation-domain backbone."""
    path = tmp_path / "longer.yaml"
    path.write_text(LONGER)
    summary = run_matrix(path, tmp_path / "x.db", workers=1)
    datasets = [t for t in summary.timings if t.stage == "dataset"]
    assert len(datasets) == 2 and all(t.cached for t in datasets)  # train and val only
    (gru,) = [t for t in summary.timings if t.stage == "prepare"]
    assert gru.fit["stages"] == {}
    assert {t.steps for t in summary.timings if t.stage == "episode"} == {90}
    first = {fit_key(c) for c in expand(load_matrix(run[0], REGISTRY), REGISTRY)} - {None}
    assert {fit_key(c) for c in expand(load_matrix(path, REGISTRY), REGISTRY)} == first
