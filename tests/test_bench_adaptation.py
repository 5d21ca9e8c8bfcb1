"""`regime bench adaptation`: closed-loop no-detect vs oracle through the runner's episode task,
checked against an independent replay of the same episode (real simulators, few episodes)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from oneline import one_line_error
from typer.testing import CliRunner

from regime.cli import app
from regime.core.benchmarks import speed as bench
from regime.core.dataset import episode_schedule
from regime.core.episode import run_episode
from regime.core.factory import make_environment
from regime.core.matrix import DetectorEntry, DomainEntry, Matrix, expand
from regime.core.registry import load_registry
from regime.core.runner import episode_seed
from regime.plugins.metrics.episode_metrics import entries


@pytest.fixture(scope="module")
def registry():
    return load_registry()


def test_maniskill_rows_match_an_independent_replay(registry):
    rows = bench.adaptation(registry, "maniskill", ["no-detect", "oracle"], episodes=2, seed=7)
    total = {r["detector"]: r for r in rows if r["transition"] == "all"}
    assert set(total) == {"no-detect", "oracle"}
    per = [r for r in rows if r["transition"] != "all"]
    assert [r["episodes"] for r in per] == [1] * 4
    for name, row in total.items():
        assert row["episodes"] == 2
        assert row["post_switch_collisions"] + row["pre_switch_collisions"] == pytest.approx(
            row["total_collisions"])
        mine = [r for r in per if r["detector"] == name]
        assert row["crt"] == pytest.approx(np.mean([r["crt"] for r in mine]), abs=1e-4)
    # the nominal program suits no partner type; the oracle is on the right one from t_s + 1
    assert total["no-detect"]["strategy_correct"] == 0.0
    assert total["oracle"]["strategy_correct"] == 1.0
    assert total["oracle"]["strategy_latency"] == 1.0

    # no-detect never alarms, so its episode is the open-loop one: replay episode 0 by hand
    matrix = Matrix(name="replay", seeds=[7], episodes_per_seed=1,
                    domains=[DomainEntry(name="maniskill")],
                    detectors=[DetectorEntry(name="no-detect")])
    (cell,) = expand(matrix, registry)
    domain = cell.spec["domain"]
    env = make_environment(domain, registry)
    schedule = episode_schedule(env, domain, cell.episode_key + "/test", 0)
    trace = run_episode(env, schedule, episode_seed(cell, 0), domain["horizon"])
    env.close()
    row = next(r for r in per if r["detector"] == "no-detect"
               and r["transition"] == schedule.transition)
    distance = trace.signal("ee_distance")
    events = entries(distance < 0.10)
    assert row["post_switch_collisions"] == np.sum(events > schedule.switch_time)
    after = np.arange(len(distance)) > schedule.switch_time
    assert row["crt"] == np.sum((distance < 0.15) & after)
    assert row["placements"] == trace.records[-1].signals["placements"]


def test_cli_json_on_overcooked_and_one_line_errors():
    runner = CliRunner()
    result = runner.invoke(app, ["bench", "adaptation", "--domain", "overcooked", "--episodes",
                                 "2", "--format", "json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    total = {r["detector"]: r for r in rows if r["transition"] == "all"}
    assert total["no-detect"]["episodes"] == total["oracle"]["episodes"] == 2
    assert {"soups_after", "strategy_correct"} <= set(total["oracle"])
    assert total["oracle"]["strategy_correct"] == 1.0
    for args, message in ((["--detector", "nope"], "unknown detector"),
                          (["--detector", "gru"], "need fitting or calibration"),
                          (["--domain", "nowhere"], "nowhere")):
        assert message in one_line_error(runner.invoke(app, ["bench", "adaptation", *args]))
