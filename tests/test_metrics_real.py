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


@pytest.fixture(scope="module")
def registry():
    return load_registry()


@pytest.mark.slow
def test_collisions_and_crt_on_a_real_maniskill_episode(registry):
    torch.set_num_threads(1)
    partners = ["blocker", "competitor", "helper", "passive"]
    env = make_environment({"name": "maniskill", "partners": partners, "options": {}}, registry)
    try:
        # a Blocker after a Passive partner, ego proceeding as if nothing changed: close calls
        schedule = Schedule((("passive", 0), ("blocker", 15)))
        trace = run_episode(env, schedule, 7, 70, fixed_strategy={"proceed": 1.0})
    finally:
        env.close()
    d = trace.signal("ee_distance")
    assert np.isfinite(d).all()
    t = np.arange(len(d))
    collision_flag, close_flag = trace.signal("collision"), trace.signal("close_range")
    crt = CloseRange().episode(trace)
    col = Collisions().episode(trace)
    assert close_flag[t > 15].sum() > 0  # the comparison below is not vacuous
    # the domain flags steps with the paper's thresholds; our metrics count the same steps
    assert crt["crt"] == close_flag[t > 15].sum()
    assert crt["close_range_total"] == close_flag.sum()
    assert col["total_collisions"] == len(entries(collision_flag > 0))
    assert col["post_switch_collisions"] + col["pre_switch_collisions"] == col["total_collisions"]
    assert Soups().episode(trace) == {}  # no kitchen here


@pytest.mark.slow
def test_soups_on_a_real_overcooked_episode(registry):
    partners = sorted(registry.names("partner", domain="overcooked"))
    env = make_environment(
        {"name": "overcooked", "partners": partners, "options": {}}, registry
    )
    try:
        schedule = env.schedule(np.random.default_rng(0), 0, 150, (60, 60),
                                [(partners[0], partners[1])], "v1")
        trace = run_episode(env, schedule, 3, 150)
    finally:
        env.close()
    assert trace.signal("soups").sum() > 0  # the scripted cooks deliver something
    out = Soups().episode(trace)
    reward, soups = trace.signal("reward"), trace.signal("soups")
    assert out["soups_before"] + out["soups_after"] == soups.sum()
    assert out["reward_total"] == reward.sum()
    assert Collisions().episode(trace) == {}  # no end-effectors in a kitchen
