"""The ManiSkill shared-workspace domain on the real simulator (few short episodes)."""

from __future__ import annotations

from collections import Counter
from itertools import permutations

import numpy as np
import pytest
import torch

from regime import Schedule
from regime.core.episode import run_episode
from regime.core.factory import make_environment, make_plugin
from regime.core.registry import load_registry

PARTNERS = ["blocker", "competitor", "helper", "passive"]


@pytest.fixture(scope="module")
def registry():
    return load_registry()


@pytest.fixture(scope="module")
def env(registry):
    torch.set_num_threads(1)
    environment = make_environment(
        {"name": "maniskill", "partners": PARTNERS, "options": {}}, registry
    )
    yield environment
    environment.close()


def play(env, schedule, seed, horizon, strategy):
    return run_episode(env, schedule, seed, horizon, fixed_strategy=strategy)


def test_registered_with_domain_info(registry, env):
    assert sorted(registry.names("partner", domain="maniskill")) == PARTNERS
    info = env.info
    assert (info.name, info.obs_dim, info.action_kind, info.action_dim) == (
        "maniskill",
        48,
        "continuous",
        4,
    )
    assert info.partner_types == tuple(PARTNERS)
    assert set(info.strategy_of_type) == set(PARTNERS)
    assert set(info.strategy_of_type.values()) <= set(info.strategies)
    assert info.control_dt == pytest.approx(0.05)
    assert env._sim is None or env._sim.control_freq == 20


def test_observation_layout_matches_simulator(env):
    from regime.plugins.maniskill.layout import OBS_DIM, OBS_LAYOUT, SLICES

    stops = [0] + [stop for _, _, stop, _ in OBS_LAYOUT]
    assert [start for _, start, _, _ in OBS_LAYOUT] == stops[:-1]
    assert stops[-1] == OBS_DIM == 48
    trace = play(env, Schedule((("blocker", 0),)), 3, 12, {"proceed": 1.0})
    obs = trace.records[-1].obs
    assert obs.shape == (48,)
    sim = env._sim
    ego, partner = sim.agent.agents
    own = {
        "ego_tcp_pose": ego.tcp.pose.raw_pose,
        "partner_tcp_pose": partner.tcp.pose.raw_pose,
        "ego_qpos": ego.robot.get_qpos(),
        "partner_qpos": partner.robot.get_qpos(),
        "cube_pose": sim.cube.pose.raw_pose,
    }
    for name, value in own.items():
        np.testing.assert_allclose(obs[SLICES[name]], value[0].numpy(), atol=1e-6)
    e, p, c = obs[0:3], obs[7:10], obs[32:35]
    np.testing.assert_allclose(obs[SLICES["cube_from_ego"]], c - e, atol=1e-6)
    np.testing.assert_allclose(obs[SLICES["cube_from_partner"]], c - p, atol=1e-6)
    assert obs[45] == pytest.approx(np.linalg.norm(p - e), abs=1e-6)
    assert trace.records[-1].signals["ee_distance"] == pytest.approx(obs[45])
    direction = obs[SLICES["direction_xy"]]
    assert np.linalg.norm(direction) == pytest.approx(1.0)
    np.testing.assert_allclose(direction, (p - e)[:2] / np.linalg.norm((p - e)[:2]), atol=1e-6)


def test_same_seed_same_records_whatever_ran_before(env):
    schedule = Schedule((("competitor", 0), ("helper", 20)))
    # another episode in between: a replay must not depend on the simulator's history
    a, c, b = (play(env, schedule, seed, 40, {"race": 1.0}) for seed in (11, 12, 11))
    for ra, rb in zip(a.records, b.records, strict=True):
        np.testing.assert_array_equal(ra.obs, rb.obs)
        assert ra.signals == rb.signals
        if ra.partner_action is not None:
            np.testing.assert_array_equal(ra.partner_action, rb.partner_action)
    assert not np.array_equal(a.records[-1].obs, c.records[-1].obs)


def test_schedule_balanced_and_switch_visible(env):
    transitions = list(permutations(PARTNERS, 2))
    schedules = [
        env.schedule(np.random.default_rng(i), i, 200, (30, 100), transitions, "single-switch")
        for i in range(48)
    ]
    assert set(Counter(s.transition for s in schedules).values()) == {4}
    times = [s.switch_time for s in schedules]
    assert min(times) >= 30 and max(times) <= 100 and len(set(times)) > 10

    trace = play(env, Schedule((("passive", 0), ("blocker", 15))), 5, 30, {"proceed": 1.0})
    types = [r.partner_type for r in trace.records]
    assert types[:15] == ["passive"] * 15 and set(types[15:]) == {"blocker"}
    assert [r.t for r in trace.records if r.signals["switch"]] == [15]
    assert trace.records[0].partner_action is None
    actions = trace.partner_actions()
    assert actions.shape == (30, 4) and np.all(np.abs(actions) <= 1.0)
    # smooth to the simulator: no TCP jump at the switch beyond what one step can move
    steps = np.linalg.norm(np.diff([r.obs[7:10] for r in trace.records], axis=0), axis=1)
    assert steps.max() < 0.05


@pytest.mark.slow
def test_partner_type_signatures(env):
    stats = {}
    for ptype in PARTNERS:
        runs = [play(env, Schedule(((ptype, 0),)), seed, 90, {"proceed": 1.0}) for seed in (1, 2)]
        path = np.mean([tr.signal("partner_path_distance")[10:].mean() for tr in runs])
        motion = np.mean(
            [np.linalg.norm(np.diff([r.obs[7:10] for r in tr.records], axis=0), axis=1).mean()
             for tr in runs]
        )
        to_cube = np.mean([np.linalg.norm([r.obs[42:45] for r in tr.records], axis=1).min()
                           for tr in runs])
        gap = np.mean([tr.signal("ee_distance").mean() for tr in runs])
        stats[ptype] = dict(path=path, motion=motion, to_cube=to_cube, gap=gap)
    assert stats["blocker"]["path"] < stats["passive"]["path"]
    assert stats["passive"]["motion"] == min(s["motion"] for s in stats.values())
    assert stats["competitor"]["to_cube"] < 0.05 < stats["passive"]["to_cube"]
    assert stats["helper"]["gap"] > max(stats["blocker"]["gap"], stats["competitor"]["gap"])


def test_ego_strategy_before_the_first_alarm_does_not_depend_on_the_initial_type(env, registry):
    """The ego starts every episode on the domain's initial strategy, so neither its strategy
    nor its own first motions tell a detector the partner's initial type (issue 9)."""
    t_s, horizon, seed = 12, 16, 31
    start = env.info.initial_weights()
    assert start == {**dict.fromkeys(env.info.strategies, 0.0), "proceed": 1.0}
    early_ego = []
    for initial in PARTNERS:
        after = "passive" if initial != "passive" else "helper"
        schedule = Schedule(((initial, 0), (after, t_s)))
        oracle = make_plugin("detector", {"name": "oracle"}, registry, env.info)
        adapter = make_plugin("adapter", {"name": "belief"}, registry, env.info)
        closed = run_episode(env, schedule, seed, horizon, 0, oracle, adapter)
        assert closed.alarms == [t_s + 1]
        assert closed.strategies[: t_s + 1] == [start] * (t_s + 1)
        assert closed.strategies[t_s + 1][env.info.strategy_of_type[after]] == 1.0
        open_loop = run_episode(env, schedule, seed, 4)  # as in training and validation data
        assert open_loop.strategies == [start] * 4
        early_ego.append(np.stack([r.obs[0:3] for r in open_loop.records[:4]]))
    for ego in early_ego[1:]:
        np.testing.assert_array_equal(ego, early_ego[0])  # before any contact: identical


@pytest.mark.slow
def test_oracle_adaptation_changes_ego_and_safety(env, registry):
    def episode(detector, before, after, seed):
        det = make_plugin("detector", {"name": detector}, registry, env.info)
        adapter = make_plugin("adapter", {"name": "belief"}, registry, env.info)
        schedule = Schedule(((before, 0), (after, 40)))
        return run_episode(env, schedule, seed, 130, 0, det, adapter)

    close = {"no-detect": 0, "oracle": 0}
    for before, after, seed in (("helper", "blocker", 21), ("helper", "competitor", 22)):
        traces = {d: episode(d, before, after, seed) for d in close}
        nd, orc = traces["no-detect"], traces["oracle"]
        ts = orc.switch_time
        assert orc.alarms == [ts + 1]
        assert orc.strategies[ts + 2] == {
            **dict.fromkeys(env.info.strategies, 0.0), env.info.strategy_of_type[after]: 1.0
        }
        assert nd.strategies[ts + 2] == nd.strategies[0]
        np.testing.assert_array_equal(nd.records[ts + 1].obs, orc.records[ts + 1].obs)
        assert not np.array_equal(nd.records[-1].obs[0:3], orc.records[-1].obs[0:3])
        for name, tr in traces.items():
            close[name] += int((tr.signal("ee_distance")[ts:] < 0.15).sum())
    assert close["oracle"] < close["no-detect"]


def test_domain_info_follows_the_partners_given():
    from pydantic import ValidationError

    from regime.plugins.maniskill.domain import SharedWorkspace
    from regime.plugins.maniskill.partners import Helper, Passive

    env = SharedWorkspace(None, {"passive": Passive(), "helper": Helper()})
    assert env.info.partner_types == ("passive", "helper")
    assert dict(env.info.strategy_of_type) == {"passive": "race", "helper": "race"}
    assert env.info.initial_strategy == "proceed"
    with pytest.raises(ValueError, match="no ego strategy"):
        SharedWorkspace(None, {"juggler": Passive()})
    with pytest.raises(ValidationError):
        SharedWorkspace.Config.model_validate({"horizon": 200})


def test_the_quaternion_fast_path_changes_no_number(env):
    """fastpath.py's product equals ManiSkill's bit for bit, on random quaternions and on a
    whole episode (every record) played with and without it."""
    from mani_skill.utils.geometry import rotation_conversions as rc

    from regime.plugins.maniskill import fastpath

    assert rc.quaternion_raw_multiply is fastpath._fast_raw_multiply  # installed by the scene
    gen = torch.Generator().manual_seed(0)
    for _ in range(2000):
        a, b = torch.randn(1, 4, generator=gen), torch.randn(1, 4, generator=gen)
        assert torch.equal(fastpath._fast_raw_multiply(a, b), fastpath._original(a, b))
    batch = torch.randn(3, 4, generator=gen)
    assert torch.equal(rc.quaternion_raw_multiply(batch, batch),
                       fastpath._original(batch, batch))  # other shapes: ManiSkill's own
    schedule = Schedule((("helper", 0), ("blocker", 25)))
    strategy = env.info.initial_weights()
    fast = play(env, schedule, 11, 60, strategy)
    fastpath.uninstall()
    try:
        plain = play(env, schedule, 11, 60, strategy)
    finally:
        fastpath.install()
    assert all(np.array_equal(x.obs, y.obs) and x.signals == y.signals
               for x, y in zip(fast.records, plain.records, strict=True))
