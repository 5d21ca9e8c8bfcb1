"""`regime bench observability`: the measures on hand-made episodes, and the watch on the real
ManiSkill and Overcooked games (the shadow never perturbs the episode and continues the old
type exactly)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from regime import ActionDistribution, PartnerPolicy, Schedule, hookimpl
from regime.cli import app
from regime.core.benchmarks import observability as obs
from regime.core.episode import run_episode
from regime.core.factory import make_environment
from regime.core.interfaces import ActionChange
from regime.core.registry import load_registry


@pytest.fixture(scope="module")
def registry():
    return load_registry()


def episode(means, sds, shadow, actions, schedule, shadow_sd=None, phases=None, obs_dim=2):
    means = np.asarray(means, dtype=float)
    horizon = len(means)
    starts = [s for _, s in schedule.segments]
    return obs.Watched(
        index=0, transition=schedule.transition, switch_time=schedule.switch_time,
        change_times=schedule.change_times,
        types=[schedule.type_at(t) for t in range(horizon)],
        segment=np.searchsorted(starts, np.arange(horizon), side="right") - 1,
        obs=np.zeros((horizon, obs_dim)), actions=np.asarray(actions, dtype=float),
        mean=means, sd=np.asarray(sds, dtype=float), shadow_mean=np.asarray(shadow, float),
        shadow_sd=np.asarray(sds if shadow_sd is None else shadow_sd, dtype=float),
        phases=phases or [None] * horizon, clip=(-1.0, 1.0))


def test_change_is_the_distance_between_consecutive_window_means():
    x = np.array([[0.0], [0.0], [1.0], [1.0], [1.0], [3.0]])
    c = obs.change(x, 1, discrete=False)
    assert np.isnan(c[0]) and c[1:].tolist() == [0.0, 1.0, 0.0, 0.0, 2.0]
    c2 = obs.change(x, 2, discrete=False)
    assert np.isnan(c2[:3]).all() and c2[3] == pytest.approx(1.0)  # mean(1,1) - mean(0,0)
    onehot = np.eye(3)[[0, 0, 1, 1]]
    assert obs.change(onehot, 2, discrete=True)[3] == pytest.approx(1.0)  # total variation


def test_within_segment_needs_the_whole_span_in_one_segment():
    segment = np.array([0, 0, 0, 1, 1, 1])
    assert obs.within_segment(segment, 2).tolist() == [False, True, True, False, True, True]


def test_divergence_counts_from_the_switch_and_in_noise_sd():
    # a^c_{t_s} is the first new action: a mean 3 sd away at t_s gives d = 1; 1.5 sd never
    schedule = Schedule((("a", 0), ("b", 3)))
    sd = np.full((6, 1), 0.1)
    nan = np.full((1,), np.nan)
    shadow = [nan, nan, nan, [0.0], [0.0], [0.0]]
    far = episode([[0.0]] * 3 + [[0.3]] * 3, sd, shadow, [[0.0]] * 3 + [[0.3]] * 3, schedule)
    d, d_llr = obs.divergence(far, discrete=False)
    assert d == 1
    # log N(0.3; 0.3, 0.1) - log N(0.3; 0, 0.1) = 4.5 per step: log 100 = 4.6 needs two
    assert d_llr == 2
    near = episode([[0.0]] * 3 + [[0.15]] * 3, sd, shadow, [[0.15]] * 6, schedule)
    assert obs.divergence(near, discrete=False)[0] is None
    late = episode([[0.0]] * 4 + [[0.3]] * 2, sd, shadow, [[0.0]] * 6, schedule)
    assert obs.divergence(late, discrete=False)[0] == 2


def test_a_deterministic_component_diverges_when_it_differs_at_all():
    schedule = Schedule((("a", 0), ("b", 1)))
    sd = np.array([[0.1, 0.0]] * 3)
    nan = np.full(2, np.nan)
    shadow = [nan, [0.0, 1.0], [0.0, 1.0]]
    ep = episode([[0.0, 1.0], [0.0, -1.0], [0.0, -1.0]], sd, shadow,
                 [[0.0, 1.0], [0.0, -1.0], [0.0, -1.0]], schedule)
    assert obs.divergence(ep, discrete=False) == (1, 1)  # the old type could not do it


def test_discrete_divergence_by_total_variation_and_likelihood_ratio():
    schedule = Schedule((("a", 0), ("b", 2)))
    nan = np.full(3, np.nan)
    old, new = [0.9, 0.05, 0.05], [0.05, 0.9, 0.05]
    ep = episode([old, old, new, new, new], np.zeros((5, 3)), [nan, nan, old, old, old],
                 np.eye(3)[[0, 0, 1, 1, 1]], schedule)
    d, d_llr = obs.divergence(ep, discrete=True)
    assert d == 1
    assert d_llr == 2  # log(0.9 / 0.05) = 2.89 per step
    assert math.log(0.9 / 0.05) * 2 >= obs.EVIDENCE > math.log(0.9 / 0.05)


def test_jump_threshold_keeps_false_alarms_at_one_per_200_switch_free_steps():
    rng = np.random.default_rng(0)
    scores = rng.random((20, 200))
    eligible = np.ones_like(scores, dtype=bool)
    tau = obs.calibrate_jump(scores, eligible, warmup=2)
    from regime.core.detection import onset_mask

    rate = (onset_mask(scores, tau, 2) & eligible).sum() / eligible.sum()
    assert rate <= obs.FALSE_ALARM_RATE
    lower = np.max(scores[scores < tau])
    assert (onset_mask(scores, lower, 2) & eligible).sum() / eligible.sum() > \
        obs.FALSE_ALARM_RATE  # the lowest such threshold


def test_pseudo_switches_are_within_segment_changes_as_large_as_a_switch():
    schedule = Schedule((("a", 0), ("b", 5)))
    # a jump of 1.0 at the switch, one of 1.2 at t = 2 inside segment a, small wiggles else
    means = [[0.0], [0.0], [1.2], [1.2], [1.2], [0.2], [0.25], [0.2]]
    ep = episode(means, np.full((8, 1), 0.1), np.full((8, 1), np.nan), means, schedule)
    ch = obs.changes([ep], ActionChange(), discrete=False)
    threshold, pseudo = obs.pseudo_switches([ep], ch, 1)
    assert threshold == pytest.approx(1.0)  # the one true switch's change
    assert pseudo[0].tolist() == [False, False, True, False, False, False, False, False]


def watched_run(env, schedule, seed, horizon, watch=None):
    env.partner_watch = watch
    try:
        if watch is not None:
            watch.start()
        return run_episode(env, schedule, seed, horizon)
    finally:
        env.partner_watch = None


@pytest.fixture(scope="module")
def workspace(registry):
    spec = {"name": "maniskill", "partners": ["blocker", "competitor", "helper", "passive"],
            "options": {}}
    env = make_environment(spec, registry)
    yield env
    env.close()


@pytest.mark.slow
def test_the_watch_never_changes_the_episode(workspace):
    schedule = Schedule((("helper", 0), ("blocker", 30)))
    plain = watched_run(workspace, schedule, 7, 60)
    watch = obs.PartnerWatch()
    watched = watched_run(workspace, schedule, 7, 60, watch)
    assert np.array_equal(plain.partner_actions(), watched.partner_actions())
    assert np.array_equal(np.stack([r.obs for r in plain.records]),
                          np.stack([r.obs for r in watched.records]))
    assert len(watch.dists) == 60
    assert watch.shadows[29] is None and watch.shadows[30] is not None


@pytest.mark.slow
def test_the_shadow_continues_the_old_type_exactly(workspace):
    # until t_s both episodes are the same; at t_s the shadow must be what the old type does
    ts = 40
    alone = obs.PartnerWatch()
    watched_run(workspace, Schedule((("competitor", 0), ("helper", 500))), 11, ts + 1, alone)
    switched = obs.PartnerWatch()
    watched_run(workspace, Schedule((("competitor", 0), ("passive", ts))), 11, ts + 1, switched)
    assert np.array_equal(switched.shadows[ts].mean, alone.dists[ts].mean)
    assert not np.array_equal(switched.dists[ts].mean, alone.dists[ts].mean)


def test_the_default_draw_is_a_clipped_gaussian_on_the_noisy_components():
    class Still(PartnerPolicy):
        name, domain = "still", "none"

        def decide(self, view):
            return ActionDistribution(mean=np.array([0.5, 0.99, -1.0]),
                                      sd=np.array([0.1, 0.1, 0.0]), clip=(-1.0, 1.0))

    policy = Still()
    policy.reset(np.random.default_rng(0))
    action = policy.act(None)
    z = np.random.default_rng(0).standard_normal(2)  # only the two noisy components draw
    assert np.allclose(action, np.clip([0.5 + 0.1 * z[0], 0.99 + 0.1 * z[1], -1.0], -1, 1))


def test_a_domain_whose_partners_hide_their_distribution_is_reported():
    class Blind(PartnerPolicy):
        name, domain = "blind", "overcooked"

        def act(self, view):
            return 0

    class Seeing(Blind):
        def decide(self, view):
            return ActionDistribution(probs=np.ones(6) / 6)

    class ThirdParty:
        @hookimpl
        def regime_register_partners(self, register):
            register("blind", Blind, domain="overcooked")

    assert not Blind.observable() and Seeing.observable()
    registry = load_registry(extra_plugins=[("blind-partner", ThirdParty())])
    spec = {"name": "overcooked", "label": "overcooked", "partners": ["lazy", "blind"]}
    problem = obs.check_observable(registry, spec)
    assert "does not support observability" in problem and "['blind']" in problem
    with pytest.raises(ValueError, match="does not support observability"):
        obs.observability(registry, spec, seed=0, episodes=1)


@pytest.fixture(scope="module")
def kitchen(registry):
    spec = {"name": "overcooked", "partners": ["erratic", "lazy", "reliable", "saboteur"],
            "options": {"layout": "cramped_room"}}
    return make_environment(spec, registry)


def test_the_kitchen_watch_never_changes_the_episode(kitchen):
    schedule = Schedule((("cooperative", 0), ("reliable", 20), ("saboteur", 45)), scored=2)
    plain = watched_run(kitchen, schedule, 3, 80)
    watch = obs.PartnerWatch()
    watched = watched_run(kitchen, schedule, 3, 80, watch)
    assert np.array_equal(plain.partner_actions(), watched.partner_actions())
    assert watch.shadows[19] is None and watch.shadows[20] is not None  # the warm-up's
    assert [d.phase for d in watch.dists[:20]] == ["warmup"] * 20
    assert all(np.isclose(d.probs.sum(), 1.0) for d in watch.dists)


def test_the_kitchen_shadow_continues_the_warm_up_and_the_old_type_exactly(kitchen):
    # every type plays the same warm-up, so a warm-up that lasts longer is the shadow's
    # continuation at t_div; and a type that goes on is the shadow's continuation at t_s
    t_div, ts = 20, 45
    longer = obs.PartnerWatch()
    watched_run(kitchen, Schedule((("cooperative", 0), ("lazy", 300)), scored=1), 8, ts + 1,
                longer)
    on = obs.PartnerWatch()
    watched_run(kitchen, Schedule((("cooperative", 0), ("reliable", t_div)), scored=1), 8,
                ts + 1, on)
    switched = obs.PartnerWatch()
    watched_run(kitchen, Schedule((("cooperative", 0), ("reliable", t_div), ("lazy", ts)),
                                  scored=2), 8, ts + 1, switched)
    assert np.array_equal(switched.shadows[t_div].probs, longer.dists[t_div].probs)
    assert np.array_equal(switched.shadows[ts].probs, on.dists[ts].probs)
    assert not np.array_equal(switched.dists[ts].probs, on.dists[ts].probs)


def test_bench_json_on_overcooked(tmp_path):
    result = CliRunner().invoke(app, ["bench", "observability", "--domain", "overcooked",
                                      "--protocol", "v2", "--episodes", "12", "--seed", "1000",
                                      "--format", "json", "--db", str(tmp_path / "o.db")])
    assert result.exit_code == 0, result.output
    figures = json.loads(result.output)
    assert figures["action_kind"] == "discrete" and figures["change_window"] == 3
    overall = figures["overall"]
    assert overall["episodes"] == 12
    for share in [*overall["diverged_within"].values(), *overall["window_accuracy"].values()]:
        assert 0.0 <= share <= 1.0
    assert {t["transition"] for t in figures["transitions"]} == {
        f"{a}->{b}" for a in ("erratic", "lazy", "reliable", "saboteur")
        for b in ("erratic", "lazy", "reliable", "saboteur") if a != b}


@pytest.mark.slow
def test_bench_json_on_maniskill(tmp_path):
    result = CliRunner().invoke(app, ["bench", "observability", "--domain", "maniskill",
                                      "--episodes", "12", "--seed", "1000", "--format", "json",
                                      "--db", str(tmp_path / "o.db")])
    assert result.exit_code == 0, result.output
    figures = json.loads(result.output)
    overall = figures["overall"]
    assert overall["episodes"] == 12
    assert set(overall["diverged_within"]) == {"1", "2", "3", "5"}
    assert set(overall["jump_rule_detection"]) == {"3", "5"}
    assert set(overall["window_accuracy"]) == {"1", "3", "5", "10"}
    for share in [*overall["diverged_within"].values(), *overall["window_accuracy"].values()]:
        assert 0.0 <= share <= 1.0
    assert len(figures["transitions"]) == 12  # every ordered transition, keyed by name
    assert {t["transition"] for t in figures["transitions"]} >= {"helper->blocker"}
    import sqlite3

    rows = sqlite3.connect(tmp_path / "o.db").execute(
        "select kind, name, figures from benchmarks").fetchall()
    assert [(k, n) for k, n, _ in rows] == [("observability", "maniskill")]
    assert json.loads(rows[0][2])["overall"] == overall


def test_bench_refuses_a_protocol_with_a_matrix():
    result = CliRunner().invoke(app, ["bench", "observability", "--matrix",
                                      "experiments/quickstart.yaml", "--protocol", "v1"])
    assert result.exit_code == 2 and "--protocol" in result.output
