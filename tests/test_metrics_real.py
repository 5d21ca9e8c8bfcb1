"""Metrics on real episodes: our definitions against the domains' own per-step flags."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from regime import Schedule
from regime.core.episode import run_episode
from regime.core.factory import make_environment
from regime.core.registry import load_registry
from regime.plugins.metrics.episode_metrics import CloseRange, Collisions, Soups, entries

T_S = 15


@pytest.fixture(scope="module")
def registry():
    return load_registry()


@pytest.fixture(scope="module")
def maniskill_trace(registry):
    torch.set_num_threads(1)
    partners = ["blocker", "competitor", "helper", "passive"]
    env = make_environment({"name": "maniskill", "partners": partners, "options": {}}, registry)
    try:
        # a Blocker after a Passive partner, ego proceeding as if nothing changed: close calls
        schedule = Schedule((("passive", 0), ("blocker", T_S)))
        return run_episode(env, schedule, 7, 70, fixed_strategy={"proceed": 1.0})
    finally:
        env.close()


@pytest.fixture(scope="module")
def overcooked_trace(registry):
    partners = sorted(registry.names("partner", domain="overcooked"))
    env = make_environment({"name": "overcooked", "partners": partners, "options": {}}, registry)
    try:
        schedule = env.schedule(np.random.default_rng(0), 0, 150, (60, 60),
                                [(partners[0], partners[1])], "v1")
        return run_episode(env, schedule, 3, 150)
    finally:
        env.close()


@pytest.mark.slow
def test_collisions_and_crt_match_the_maniskill_flags(maniskill_trace):
    trace = maniskill_trace
    t = np.arange(trace.horizon)
    collision_flag, close_flag = trace.signal("collision"), trace.signal("close_range")
    assert close_flag[t > T_S].sum() > 0  # the comparison below is not vacuous
    crt, col = CloseRange().episode(trace), Collisions().episode(trace)
    # the domain flags steps with the paper's thresholds; our metrics count the same steps
    assert crt["crt"] == close_flag[t > T_S].sum()
    assert crt["close_range_total"] == close_flag.sum()
    assert col["total_collisions"] == len(entries(collision_flag > 0))
    assert col["post_switch_collisions"] + col["pre_switch_collisions"] == col["total_collisions"]
    assert Soups().episode(trace) == {}  # no kitchen here


@pytest.mark.slow
def test_soups_on_a_real_overcooked_episode(overcooked_trace):
    trace = overcooked_trace
    reward, soups = trace.signal("reward"), trace.signal("soups")
    assert soups.sum() > 0  # the scripted cooks deliver something
    out = Soups().episode(trace)
    assert out["soups_before"] + out["soups_after"] == soups.sum()
    assert out["reward_total"] == reward.sum()
    assert Collisions().episode(trace) == {}  # no end-effectors in a kitchen


@pytest.mark.slow
@pytest.mark.parametrize("domain", ["maniskill", "overcooked"])
def test_every_registered_metric_returns_named_floats(registry, request, domain):
    trace = request.getfixturevalue(f"{domain}_trace")
    for name in registry.names("metric"):
        metric = registry.get("metric", name)()
        if metric.domains is not None and domain not in metric.domains:
            continue
        values = metric.episode(trace)
        assert all(isinstance(k, str) and isinstance(v, float) for k, v in values.items()), name
