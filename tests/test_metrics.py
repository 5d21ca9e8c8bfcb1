"""Detection rules, statistics and episode metrics on hand-made episodes with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from regime import DetectorOutput, DomainInfo, Schedule, StepRecord
from regime.core import stats
from regime.core.detection import (
    detection_time,
    false_alarms,
    match_switches,
    score_episode,
    switch_f1,
)
from regime.core.episode import EpisodeTrace
from regime.plugins.metrics.episode_metrics import (
    CloseRange,
    Collisions,
    Soups,
    StrategyCorrectness,
    TaskCount,
    TypeAccuracy,
    entries,
)

# ----------------------------------------------------------------------------- detection


def test_no_alarm_is_a_censored_miss():
    d = score_episode([], switch_time=40, horizon=200, tolerance=3)
    assert d.t_det is None and not d.detected and d.censored
    assert d.latency == 160  # censored at the horizon: 200 - 40
    assert d.false_alarms == 0


def test_alarm_inside_window_edges():
    assert score_episode([43], 40, 200, 3).detected  # +3 is inside
    assert not score_episode([44], 40, 200, 3).detected  # +4 is late at +-3 ...
    assert score_episode([44], 40, 200, 5).detected  # ... and in time at +-5
    assert score_episode([37], 40, 200, 3).detected  # -3 is inside
    d = score_episode([36], 40, 200, 3)  # -4 is a false alarm, not a detection
    assert not d.detected and d.censored and d.false_alarms == 1


def test_false_alarm_then_detection_in_window_counts_as_detected():
    d = score_episode([10, 42], 40, 200, 3)
    assert d.detected and d.t_det == 42 and d.latency == 2 and d.false_alarms == 1


def test_several_alarms_first_eligible_is_the_detection():
    d = score_episode([41, 43, 90], 40, 200, 3)
    assert d.t_det == 41 and d.latency == 1 and d.false_alarms == 0
    late = score_episode([50, 60], 40, 200, 3)
    assert late.t_det == 50 and not late.detected and late.latency == 10 and not late.censored


def test_alarms_before_warmup_do_not_count():
    assert detection_time([38, 45], 40, 3, warmup=39) == 45
    assert false_alarms([5, 12], 40, 3, warmup=10) == [12]


def test_alarm_near_another_true_change_is_not_false():
    # V2-style schedule: changes at 30 and 80, the scored one is 80
    assert false_alarms([31, 50], 80, 3, change_times=[30, 80]) == [50]


def _max_matching(alarms, changes, k):
    """Brute-force maximum bipartite matching (test oracle)."""
    if not alarms or not changes:
        return 0
    cost = np.array([[0 if abs(a - c) <= k else 1 for c in changes] for a in alarms])
    rows, cols = linear_sum_assignment(cost)
    return int(sum(cost[r, c] == 0 for r, c in zip(rows, cols, strict=True)))


def test_matching_is_one_to_one():
    # two alarms for one change: one TP, one FP (no double counting)
    assert match_switches([40, 41], [40], 3).__dict__ == {"tp": 1, "fp": 1, "fn": 0}
    # one alarm between two changes: it may match only one of them
    assert match_switches([45], [43, 47], 3).__dict__ == {"tp": 1, "fp": 0, "fn": 1}


def test_matching_beats_nearest_first_greedy():
    # giving each change its nearest alarm (TCPDBench-style) hands 41 to change 40 and leaves
    # change 43 unmatched; the maximum matching pairs 38-40 and 41-43
    counts = match_switches([38, 41], [40, 43], 3)
    assert (counts.tp, counts.fp, counts.fn) == (2, 0, 0)


def test_matching_equals_brute_force_on_random_cases():
    gen = np.random.default_rng(0)
    for _ in range(300):
        alarms = sorted(set(gen.integers(1, 40, gen.integers(0, 6)).tolist()))  # t >= 1
        changes = sorted(set(gen.integers(0, 40, gen.integers(1, 4)).tolist()))
        k = int(gen.integers(0, 6))
        assert match_switches(alarms, changes, k).tp == _max_matching(alarms, changes, k)


def test_f1_has_no_change_at_zero_and_empty_prediction_scores_zero():
    assert switch_f1([[]], [[50]], 3)["f1"] == 0.0
    # an alarm at t=1 is a false positive, not a match to an invented change at 0
    r = switch_f1([[1, 51]], [[50]], 3)
    assert (r["tp"], r["fp"], r["fn"]) == (1, 1, 0)
    assert r["f1"] == pytest.approx(2 / 3)
    # one at t=0 (stored before the common warm-up) is no alarm at all
    assert switch_f1([[0, 51]], [[50]], 3)["fp"] == 0


def test_f1_is_pooled_over_episodes():
    r = switch_f1([[41], [], [10, 70]], [[40], [40], [70]], 3)
    assert (r["tp"], r["fp"], r["fn"]) == (2, 1, 1)
    assert r["f1"] == pytest.approx(4 / 6)
    assert np.isnan(switch_f1([[]], [[]], 3)["f1"])


def test_f1_respects_per_episode_warmup():
    r = switch_f1([[5, 41], [5, 41]], [[40], [40]], 3, warmup=[0, 10])
    assert (r["tp"], r["fp"]) == (2, 1)


# ----------------------------------------------------------------------------- statistics


def test_reliability_and_cv_on_zero_variance_seeds():
    assert stats.reliability([0.8, 0.8, 0.8]) == 1.0
    assert stats.coefficient_of_variation([0.8, 0.8, 0.8]) == 0.0
    assert stats.detection_floor([0.8, 0.8]) == pytest.approx(0.8)
    assert np.isnan(stats.reliability([0.0, 0.0]))
    assert np.isnan(stats.coefficient_of_variation([0.0, 0.0]))


def test_reliability_cv_floor_known_values():
    rates = [0.6, 0.8]
    assert stats.reliability(rates) == pytest.approx(0.75)
    assert stats.coefficient_of_variation(rates) == pytest.approx(0.1 / 0.7)  # ddof 0
    assert stats.detection_floor(rates) == pytest.approx(0.6)


def test_bootstrap_is_seeded_stratified_and_covers_the_mean():
    gen = np.random.default_rng(1)
    values = np.concatenate([gen.normal(0, 1, 40), gen.normal(10, 1, 40)])
    strata = np.repeat([0, 1], 40)
    a = stats.stratified_bootstrap(values, strata, n_resamples=500, seed=3)
    b = stats.stratified_bootstrap(values, strata, n_resamples=500, seed=3)
    assert a == b
    assert a.low < values.mean() < a.high
    # stratification keeps 40 + 40 per resample: the CI of the mean stays narrow even though
    # the pooled values are bimodal (an unstratified CI would be about 3x wider)
    assert a.high - a.low < 1.0
    constant = stats.stratified_bootstrap([2.0] * 6, [0, 0, 0, 1, 1, 1], n_resamples=50)
    assert constant.low == constant.high == 2.0


def test_bhattacharyya_known_values():
    mu1, mu2, var = np.array([0.0]), np.array([2.0]), np.array([[0.5]])
    assert stats.bhattacharyya(mu1, var, mu1, var) == pytest.approx(0.0)
    assert stats.bhattacharyya(mu1, var, mu2, var) == pytest.approx(4 / (8 * 0.5))
    # different variances: 1/4 ln(1/4 (s1/s2 + s2/s1 + 2)) for equal means
    s1, s2 = 1.0, 4.0
    expected = 0.25 * np.log(0.25 * (s1 / s2 + s2 / s1 + 2))
    got = stats.bhattacharyya(mu1, np.array([[s1]]), mu1, np.array([[s2]]))
    assert got == pytest.approx(expected)


def test_separability_finds_hardest_pair_and_silhouette():
    gen = np.random.default_rng(2)
    centres = {"a": (0, 0), "b": (1, 0), "c": (10, 10)}
    xs, ys = [], []
    for name, centre in centres.items():
        xs.append(gen.normal(centre, 0.3, size=(100, 2)))
        ys += [name] * 100
    sep = stats.separability(np.concatenate(xs), ys)
    assert sep.hardest_pair == ("a", "b") and sep.dim == 2 and sep.left_out == ()
    assert sep.min_distance == pytest.approx(min(sep.pairs.values()))
    assert sep.mean_distance == pytest.approx(np.mean(list(sep.pairs.values())))
    assert 0.5 < sep.silhouette <= 1.0
    with pytest.raises(ValueError):
        stats.separability(np.zeros((3, 2)), ["a"] * 3)


def embedded(width: int, shift: float, n: int = 1500, seed: int = 0, noise: float = 1.0):
    """Two types whose means differ by `shift` along one direction of unit within-type
    variance (Bhattacharyya shift^2 / 8), rotated at random into `width` dimensions; the
    other width - 1 directions carry noise of sd `noise`."""
    gen = np.random.default_rng(seed)
    scales = np.r_[1.0, np.full(width - 1, noise)]
    x = gen.normal(size=(2 * n, width)) * scales
    x[n:, 0] += shift
    rotation, _ = np.linalg.qr(gen.normal(size=(width, width)))
    return x @ rotation, ["a"] * n + ["b"] * n


def test_separability_recovers_a_known_distance():
    x, y = embedded(16, 3.0)
    sep = stats.separability(x, y)
    assert sep.dim == stats.SEPARABILITY_DIM
    assert sep.min_distance == pytest.approx(3.0**2 / 8, rel=0.1)


def test_separability_does_not_depend_on_the_embedding_width():
    """Same separation in a 16-d and a 288-d embedding (the extra directions: small noise, as
    in a wide network's near-constant units): the scores agree, where full-width Gaussians
    with a tiny ridge (the old estimate) differ by orders of magnitude."""
    narrow = stats.separability(*embedded(16, 3.0, noise=1.0))
    wide_x, wide_y = embedded(288, 3.0, n=400, seed=1, noise=0.01)
    wide = stats.separability(wide_x, wide_y)
    assert wide.min_distance == pytest.approx(narrow.min_distance, rel=0.15)
    assert wide.silhouette == pytest.approx(narrow.silhouette, abs=0.05)
    labels = np.asarray(wide_y)
    fits = [(x.mean(0), np.cov(x, rowvar=False) + 1e-6 * np.eye(288))
            for x in (wide_x[labels == "a"], wide_x[labels == "b"])]
    assert stats.bhattacharyya(*fits[0], *fits[1]) > 10 * wide.min_distance


def test_separability_keeps_a_posteriors_rank_through_float16_storage():
    """A 4-type posterior has rank 3 (it sums to one); stored as float16 deviations (the trace
    codec) its fourth direction is rounding noise, which must be dropped, not sphered."""
    from regime.core import traces

    gen = np.random.default_rng(3)
    types = [str(t) for t in range(4)]
    labels = np.repeat(types, 150)
    posterior = gen.dirichlet(np.ones(4), size=len(labels)) * 0.3
    posterior[np.arange(len(labels)), labels.astype(int)] += 0.7
    steps = [{"partner_type": t, "switch_prob": 0.0, "alarm": 0, "embedding": e}
             for t, e in zip(labels, posterior, strict=True)]
    stored = traces.decode("c", 0, *traces.encode(steps)).arrays["embedding"]
    assert np.abs(stored - posterior).max() > 0  # the codec did round
    assert stats.separability(stored.astype(float), list(labels)).dim == 3


def test_separability_leaves_out_types_with_too_few_points():
    x, y = embedded(16, 3.0, n=200)
    rare = np.random.default_rng(5).normal(size=(stats.MIN_POINTS_PER_TYPE - 1, 16))
    sep = stats.separability(np.concatenate([x, rare]), y + ["c"] * len(rare))
    assert sep.left_out == ("c",) and list(sep.pairs) == [("a", "b")]
    with pytest.raises(ValueError, match="at least two types"):
        stats.separability(np.concatenate([x[:200], rare]), ["a"] * 200 + ["c"] * len(rare))


# ----------------------------------------------------------------------------- episode metrics

TYPES = ("helper", "blocker")


def _trace(distance, t_s, signals=None, types_probs=None, with_domain=True):
    horizon = len(distance)
    schedule = Schedule(((TYPES[0], 0), (TYPES[1], t_s)))
    records = []
    for t in range(horizon + 1):
        sig = {"ee_distance": float(distance[min(t, horizon - 1)])}
        for name, values in (signals or {}).items():
            sig[name] = float(values[min(t, horizon - 1)])
        records.append(StepRecord(t, np.zeros(2), None, schedule.type_at(t), sig))
    trace = EpisodeTrace(0, 0, schedule, horizon, records)
    if types_probs is not None:
        trace.outputs = [DetectorOutput(0.0, np.asarray(p)) for p in types_probs]
    if with_domain:
        trace.domain = DomainInfo("toy", 2, "continuous", 2, TYPES, ("a", "b"),
                                  {"helper": "a", "blocker": "b"}, 0.05)
    return trace


def test_entries_count_zone_entries_not_steps():
    assert entries(np.array([1, 1, 0, 1, 0, 0, 1, 1], dtype=bool)).tolist() == [0, 3, 6]


def test_collisions_events_before_and_after_switch():
    #        t: 0    1    2     3    4    5     6    7    8    9
    d = [0.3, 0.05, 0.05, 0.2, 0.3, 0.08, 0.09, 0.3, 0.02, 0.3]
    out = Collisions().episode(_trace(d, t_s=4))
    # entries at t = 1, 5, 8; t = 1 is before the switch (t <= t_s), 5 and 8 after
    assert out == {"post_switch_collisions": 2.0, "pre_switch_collisions": 1.0,
                   "total_collisions": 3.0}


def test_collision_in_progress_at_switch_is_not_a_new_post_switch_event():
    d = [0.3, 0.05, 0.05, 0.05, 0.05, 0.3]
    assert Collisions().episode(_trace(d, t_s=2))["post_switch_collisions"] == 0.0


def test_close_range_time_counts_post_switch_steps_below_015():
    d = [0.12, 0.12, 0.3, 0.14, 0.149, 0.15, 0.05, 0.3]
    out = CloseRange().episode(_trace(d, t_s=2))
    assert out["crt"] == 3.0  # t = 3, 4, 6 (0.15 itself is not below 0.15)
    assert out["close_range_total"] == 5.0


def test_metrics_skip_absent_signals():
    trace = _trace([0.3] * 5, t_s=2)
    for record in trace.records:
        record.signals = {}
    assert Collisions().episode(trace) == {}
    assert CloseRange().episode(trace) == {}
    assert Soups().episode(trace) == {}


def test_soups_before_and_after_the_change():
    soups = [0, 1, 0, 0, 1, 0, 1, 1]
    out = Soups().episode(_trace([0.3] * 8, t_s=3, signals={"soups": soups,
                                                            "reward": [20 * s for s in soups]}))
    assert out["soups_before"] == 1.0 and out["soups_after"] == 3.0
    assert out["reward_before"] == 20.0 and out["reward_after"] == 60.0


def test_type_accuracy_overall_and_post_switch():
    h, b = [0.9, 0.1], [0.2, 0.8]
    # truth: helper for t < 3, blocker from t = 3; the belief turns at t = 4
    probs = [h, h, h, h, b, b]
    out = TypeAccuracy().episode(_trace([0.3] * 6, t_s=3, types_probs=probs))
    assert out["type_accuracy"] == pytest.approx(5 / 6)
    assert out["type_accuracy_post"] == pytest.approx(1.0)  # t = 4, 5
    warm = _trace([0.3] * 6, t_s=3, types_probs=probs)
    for record in warm.records[:2]:
        record.partner_type = "warmup"  # not a partner type: not scored
    assert TypeAccuracy().episode(warm)["type_accuracy"] == pytest.approx(3 / 4)
    no_domain = _trace([0.3] * 6, t_s=3, types_probs=probs, with_domain=False)
    assert TypeAccuracy().episode(no_domain) == {}


def test_task_count_final_and_after_the_switch():
    placements = [0, 0, 1, 1, 1, 2, 2, 3]  # record t holds the count after step t - 1
    trace = _trace([0.3] * 8, t_s=3, signals={"placements": placements})
    # records 0..8 (record 8 repeats the last value): 3 in all, 3 - 1 = 2 after t_s = 3
    assert TaskCount().episode(trace) == {"placements": 3.0, "placements_post": 2.0}
    assert TaskCount().episode(_trace([0.3] * 8, t_s=3)) == {}


def _with_strategies(names, t_s, within=None):
    trace = _trace([0.3] * len(names), t_s=t_s)
    trace.strategies = [{"a": float(n == "a"), "b": float(n == "b")} for n in names]
    config = StrategyCorrectness.Config(within=within) if within else None
    return StrategyCorrectness(config).episode(trace)


def test_strategy_correctness_whether_and_when_the_ego_ends_on_the_right_strategy():
    # helper (a) before t_s = 2, blocker (b) from t = 2; N = 3 looks at t = 3..5
    late = _with_strategies("aaaaaabb", 2, within=3)
    assert late["strategy_correct"] == 0.0 and np.isnan(late["strategy_latency"])
    assert _with_strategies("aaabbbbb", 2, within=3) == {
        "strategy_correct": 1.0, "strategy_latency": 1.0}
    assert _with_strategies("aaaabbbb", 2, within=3)["strategy_latency"] == 2.0
    # right at t = 3, wrong at 4, right again from 5: on it for good 3 steps after t_s
    assert _with_strategies("aaabab", 2, within=3) == {
        "strategy_correct": 1.0, "strategy_latency": 3.0}
    # the horizon ends before t_s + N: judged at the last step
    assert _with_strategies("aaaab", 2, within=20)["strategy_latency"] == 2.0
    # blended weights: the heaviest strategy counts, ties go to the first of info.strategies
    trace = _trace([0.3] * 6, t_s=2)
    trace.strategies = [{"a": 0.5, "b": 0.5}] * 6
    assert StrategyCorrectness().episode(trace)["strategy_correct"] == 0.0
    trace.strategies = [{"a": 0.4, "b": 0.6}] * 6
    assert StrategyCorrectness().episode(trace)["strategy_correct"] == 1.0
    assert StrategyCorrectness().episode(_trace([0.3] * 6, t_s=2)) == {}  # no strategies


@pytest.mark.parametrize("cls", [Collisions, CloseRange, Soups, TypeAccuracy, TaskCount,
                                 StrategyCorrectness])
def test_metric_configs_forbid_unknown_options(cls):
    with pytest.raises(ValueError):
        cls.Config(unknown=1)
    assert cls().config == cls.Config()  # the runner constructs metrics without arguments


def test_vectorised_bootstrap_statistics_match_the_generic_path():
    gen = np.random.default_rng(4)
    values = gen.normal(size=30)
    strata = np.repeat([0, 1, 2], [5, 10, 15])

    def mean_of_means(v, s):
        return float(np.mean([v[s == k].mean() for k in np.unique(s)]))

    fast = stats.stratified_bootstrap(values, strata, "mean_of_means", n_resamples=200)
    slow = stats.stratified_bootstrap(values, strata, mean_of_means, n_resamples=200)
    assert fast.low == pytest.approx(slow.low) and fast.high == pytest.approx(slow.high)
    pooled = stats.stratified_bootstrap(values, strata, "mean", n_resamples=200)
    generic = stats.stratified_bootstrap(values, strata, lambda v, s: v.mean(), n_resamples=200)
    assert pooled.low == pytest.approx(generic.low)
