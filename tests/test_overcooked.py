"""The Overcooked domain on the real overcooked-ai 1.1.0 game (few short episodes)."""

from __future__ import annotations

import os
from itertools import combinations

import numpy as np
import pytest

from regime import CacheWarning, Schedule
from regime.core.dataset import EpisodeSet
from regime.core.episode import run_episode
from regime.core.factory import make_environment, make_plugin
from regime.core.matrix import expand, load_matrix
from regime.core.registry import load_registry

PARTNERS = ["erratic", "lazy", "reliable", "saboteur"]
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def registry():
    return load_registry()


def make_env(registry, layout="cramped_room", **options):
    spec = {"name": "overcooked", "partners": PARTNERS, "options": {"layout": layout, **options}}
    return make_environment(spec, registry)


@pytest.fixture(scope="module")
def env(registry):
    return make_env(registry)


def diverging(partner: str, t_div: int) -> Schedule:
    return Schedule((("cooperative", 0), (partner, t_div)), scored=1)


def play(env, schedule, seed, horizon, strategy=None, detector=None, adapter=None):
    return run_episode(
        env, schedule, seed, horizon, fixed_strategy=strategy, detector=detector, adapter=adapter
    )


def test_registered_with_domain_info(registry, env):
    assert sorted(registry.names("partner", domain="overcooked")) == PARTNERS
    info = env.info
    assert (info.obs_dim, info.action_kind, info.action_dim) == (192, "discrete", 6)
    assert info.partner_types == ("cooperative", *PARTNERS)
    assert set(info.strategy_of_type) == set(info.partner_types)
    assert set(info.strategy_of_type.values()) <= set(info.strategies)
    assert registry.get("domain", "overcooked").protocols == ("v1", "v2")


def test_observation_is_both_players_features(env):
    record = env.reset(0, diverging("lazy", 30), 10)
    assert record.t == 0 and record.partner_action is None
    assert record.obs.shape == (192,) and record.obs.dtype == np.float32
    features = env.kitchen.mdp.featurize_state(env.game.state, env.kitchen.mlam)
    assert np.array_equal(record.obs, np.concatenate(features).astype(np.float32))
    for t in range(1, 6):
        record = env.step({"team": 1.0})
        assert record.t == t and record.obs.shape == (192,)
        assert isinstance(record.partner_action, int) and 0 <= record.partner_action < 6
        assert record.partner_type == "cooperative"
        assert {"reward", "soups", "ego_soups", "partner_soups", "distance"} <= set(record.signals)


def test_types_identical_before_divergence_and_distinct_after(env):
    t_div, horizon = 32, 90
    actions = {}
    for partner in PARTNERS:
        trace = play(env, diverging(partner, t_div), 5, horizon, {"team": 1.0})
        actions[partner] = trace.partner_actions()
        assert [r.partner_type for r in trace.records[:t_div]] == ["cooperative"] * t_div
        assert trace.records[t_div].partner_type == partner
    first = actions[PARTNERS[0]]
    for partner in PARTNERS[1:]:
        assert np.array_equal(actions[partner][:t_div], first[:t_div]), partner
    for a, b in combinations(PARTNERS, 2):
        assert not np.array_equal(actions[a][t_div:], actions[b][t_div:]), (a, b)


def test_same_seed_same_episode(registry, env):
    schedule = diverging("erratic", 35)
    a = play(env, schedule, 11, 60, {"solo": 1.0})
    other = make_env(registry)  # a fresh environment replays it exactly
    b = play(other, schedule, 11, 60, {"solo": 1.0})
    c = play(env, schedule, 12, 60, {"solo": 1.0})
    obs = [np.stack([r.obs for r in trace.records]) for trace in (a, b)]
    assert np.array_equal(*obs)
    assert np.array_equal(a.partner_actions(), b.partner_actions())
    assert [r.signals for r in a.records] == [r.signals for r in b.records]
    assert not np.array_equal(a.partner_actions(), c.partner_actions())


def test_schedules_follow_the_protocols(env):
    transitions = [(a, b) for a in PARTNERS for b in PARTNERS if a != b]
    rng = np.random.default_rng(0)
    v1 = [env.schedule(rng, i, 200, (30, 100), transitions, "v1") for i in range(8)]
    cycle = list(dict.fromkeys(b for _, b in transitions))  # balanced by episode index
    assert [s.segments[1][0] for s in v1] == cycle + cycle
    for s in v1:
        assert s.segments[0] == ("cooperative", 0) and s.scored == 1
        assert 30 <= s.switch_time <= 50  # paper: t_div ~ U[30, 50]
    v2 = [env.schedule(rng, i, 200, (80, 120), transitions, "v2") for i in range(12)]
    assert [s.transition for s in v2] == [f"{a}->{b}" for a, b in transitions]
    for s in v2:
        (_, t0), (_, t_div), (_, t_s) = s.segments
        assert t0 == 0 and 30 <= t_div <= 50 and 80 <= t_s <= 120 and t_s >= t_div + 20
        assert s.scored == 2 and s.switch_time == t_s
        assert {name for name, _ in s.segments} <= set(env.info.partner_types)
    with pytest.raises(ValueError, match="horizon"):
        env.schedule(rng, 0, 50, (30, 40), transitions, "v2")


def test_planner_cache_goes_to_our_folder(tmp_path):
    """The package's own planner folder is never written: it may be read-only."""
    import overcooked_ai_py.data.planners as data_planners

    from regime.plugins.overcooked import compat

    package_dir = os.path.dirname(data_planners.__file__)
    before = sorted(os.listdir(package_dir))
    previous = compat.planner_dir()
    try:
        compat.use_planner_dir(tmp_path)
        kitchen = compat.load_layout("cramped_room")
        assert compat.load_layout("cramped_room") is kitchen  # once per process
        assert {"cramped_room_am.pkl", "cramped_room_counters_mp.pkl"} <= set(
            os.listdir(tmp_path)
        )
        game = compat.make_env(kitchen, horizon=5)
        game.step(((0, 0), (0, 0)))  # the step that raises PermissionError on a read-only install
        (tmp_path / "cramped_room_am.pkl").write_bytes(b"\x80\x05not a pickle")  # killed writer
        compat.forget_layouts()
        with pytest.warns(CacheWarning, match="content hash mismatch"):  # said, then rebuilt
            assert compat.load_layout("cramped_room").mlam.mdp == kitchen.mdp
    finally:
        compat.use_planner_dir(previous)
        compat.forget_layouts()
    assert sorted(os.listdir(package_dir)) == before


def test_oracle_adaptation_changes_the_ego(registry, env):
    """Against a partner turned lazy the team ego waits for onions that never come; the
    oracle-adapted ego cooks alone and delivers more."""
    t_div, horizon = 40, 150
    schedule = diverging("lazy", t_div)
    fixed = play(env, schedule, 0, horizon)
    oracle = make_plugin("detector", {"name": "oracle"}, registry, env.info)
    adapter = make_plugin("adapter", {"name": "belief"}, registry, env.info)
    adapted = play(env, schedule, 0, horizon, detector=oracle, adapter=adapter)
    assert adapted.alarms == [t_div + 1]
    obs_fixed = np.stack([r.obs for r in fixed.records])
    obs_adapted = np.stack([r.obs for r in adapted.records])
    assert np.array_equal(obs_fixed[: t_div + 2], obs_adapted[: t_div + 2])
    assert not np.array_equal(obs_fixed[t_div + 2 :], obs_adapted[t_div + 2 :])
    after = slice(t_div + 1, None)
    assert np.nansum(adapted.signal("soups")[after]) > np.nansum(fixed.signal("soups")[after])


def test_ego_strategy_before_the_first_alarm_does_not_depend_on_the_first_type(registry, env):
    """v2: whichever type the partner diverges into, the ego starts on `team` (the strategy of
    the shared cooperative warm-up) and keeps it until the first alarm (issue 9)."""
    t_div, t_s, horizon = 30, 45, 48
    start = env.info.initial_weights()
    assert start == {"team": 1.0, "solo": 0.0, "guard": 0.0}
    for first in PARTNERS:
        second = "lazy" if first != "lazy" else "reliable"
        schedule = Schedule((("cooperative", 0), (first, t_div), (second, t_s)), scored=2)
        oracle = make_plugin("detector", {"name": "oracle"}, registry, env.info)
        adapter = make_plugin("adapter", {"name": "belief"}, registry, env.info)
        closed = play(env, schedule, 4, horizon, detector=oracle, adapter=adapter)
        assert closed.alarms == [t_div + 1, t_s + 1]
        assert closed.strategies[: t_div + 1] == [start] * (t_div + 1)
        assert play(env, schedule, 4, 5).strategies == [start] * 5  # open loop


def test_episodes_become_a_dataset(env):
    traces = [play(env, diverging(p, 30), i, 40) for i, p in enumerate(PARTNERS[:2])]
    data = EpisodeSet.from_traces(env.info, traces)
    assert data.obs.shape == (2, 40, 192) and data.actions.dtype == np.int64
    assert data.types[0, 0] == env.info.type_index("cooperative")
    assert data.types[1, -1] == env.info.type_index(PARTNERS[1])


def test_smoke_matrix_validates(registry):
    matrix = load_matrix(os.path.join(REPO, "experiments", "smoke-overcooked.yaml"), registry)
    cells = expand(matrix, registry)
    protocols = {(c.domain_label, c.spec["domain"]["protocol"]) for c in cells}
    assert {p for _, p in protocols} == {"v1", "v2"}
    assert {c.detector for c in cells} == {"no-detect", "oracle"}


def test_lazy_idles_and_saboteur_hides_soups(env):
    t_div, horizon = 30, 150
    lazy = play(env, diverging("lazy", t_div), 2, horizon, {"solo": 1.0}).partner_actions()
    after = lazy[t_div:]
    assert 5 not in after  # never interacts
    assert np.mean(after == 4) > 0.7  # mostly stays put

    env.reset(2, diverging("saboteur", t_div), horizon)
    counters = set(env.kitchen.mdp.get_counter_locations())
    dumped, partner_soups = False, 0.0
    for t in range(horizon):
        record = env.step({"solo": 1.0})  # the ego cooks; the saboteur takes the soups
        objects = env.game.state.objects.values()
        dumped |= any(o.name == "soup" and o.position in counters for o in objects)
        if t >= t_div:
            partner_soups += record.signals["partner_soups"]
    assert dumped and partner_soups == 0


@pytest.mark.parametrize(
    "layout",
    ["asymmetric_advantages", pytest.param("counter_circuit_o_1order", marks=pytest.mark.slow)],
)
def test_other_layouts_play_both_protocols(registry, layout):
    env = make_env(registry, layout)
    transitions = [("lazy", "reliable"), ("saboteur", "erratic")]
    rng = np.random.default_rng(1)
    for protocol in ("v1", "v2"):
        schedule = env.schedule(rng, 1, 120, (75, 90), transitions, protocol)
        trace = play(env, schedule, 3, 120, {"solo": 1.0})
        assert np.stack([r.obs for r in trace.records]).shape == (121, 192)
        labels = [r.partner_type for r in trace.records]
        assert labels[schedule.switch_time] == schedule.segments[schedule.scored][0]
        assert set(labels) == {name for name, _ in schedule.segments}


# sha256 of the partner actions of 12 episodes (below) played by the cooks as they were before
# they exposed their distribution (decide/draw, issue 18): acting through decide/draw must
# play the very same episodes, so every stored Overcooked cell keeps its meaning
BEFORE_DECIDE = "a83ba2b41985417e8aeed2922b5c5879bd7beb03d88b752ca07cd34d520fef52"


def test_acting_through_decide_and_draw_plays_the_same_episodes_as_before(env):
    import hashlib
    import json
    from itertools import permutations

    digest = hashlib.sha256()
    pairs = permutations(["reliable", "lazy", "saboteur", "erratic"], 2)
    for i, (before, after) in enumerate(pairs):
        schedule = Schedule((("cooperative", 0), (before, 20), (after, 50)), scored=2)
        trace = play(env, schedule, 300 + i, 120)
        digest.update(json.dumps([r.partner_action for r in trace.records]).encode())
    assert digest.hexdigest() == BEFORE_DECIDE


def test_a_pick_says_how_often_its_draw_takes_each_action():
    from regime.plugins.overcooked.compat import Action
    from regime.plugins.overcooked.cook import either, random_key, random_motion, uniform

    picks = {
        "motion": random_motion(0.3),
        "key or motion": either(0.5, random_key(), random_motion(0.9)),
        "side step": uniform([Action.STAY, (0, 1), (1, 0)]),
    }
    rng = np.random.default_rng(5)
    for name, pick in picks.items():
        assert pick.probs.sum() == pytest.approx(1.0), name
        drawn = [Action.ACTION_TO_INDEX[pick.sample(rng)] for _ in range(20000)]
        freq = np.bincount(drawn, minlength=len(pick.probs)) / len(drawn)
        assert np.abs(freq - pick.probs).max() < 0.015, (name, freq, pick.probs)
