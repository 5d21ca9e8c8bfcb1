"""BOCPD as a detector: size, and that s_t is the recursion over the GRU's causal errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from regime import DomainInfo
from regime.core.fitting import FitContext
from regime.core.interfaces import EpisodeContext
from regime.core.registry import load_registry
from regime.plugins.bocpd.recursion import NormalGamma, RunLengthPosterior

REGISTRY = load_registry()
MANISKILL = DomainInfo("maniskill-shape", 48, "continuous", 4,
                       ("helper", "competitor", "blocker", "passive"), ("s",), {}, 0.05)
OVERCOOKED = DomainInfo("overcooked-shape", 192, "discrete", 6,
                        ("reliable", "lazy", "saboteur", "erratic"), ("s",), {}, 0.2)
TARGET = 226_000  # paper Table "Inference": BOCPD 226K


def build(info, tmp_path, **params):
    cls = REGISTRY.get("detector", "bocpd")
    det = cls(cls.Config(**params), info)
    backbone = REGISTRY.get("backbone", "state-mlp")(None, info)
    det.init_untrained(FitContext(0, {"window": 50}, backbone, tmp_path, info))
    return det


def episode(info, steps, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(steps, info.obs_dim)).astype(np.float32)
    if info.action_kind == "discrete":
        prev = rng.integers(0, info.action_dim, steps)
    else:
        prev = rng.normal(size=(steps, info.action_dim)).astype(np.float32)
    return obs, prev


def stream(det, obs, prev):
    det.reset(EpisodeContext(det.domain, len(obs), 0))
    return [det.step(obs[t], None if t == 0 else prev[t]) for t in range(len(obs))]


@pytest.mark.parametrize("info", [MANISKILL, OVERCOOKED], ids=["maniskill", "overcooked"])
def test_parameter_count_within_ten_percent_of_the_paper(info, tmp_path):
    det = build(info, tmp_path)
    assert abs(det.parameter_count() / TARGET - 1) <= 0.10


@pytest.mark.parametrize("info", [MANISKILL, OVERCOOKED], ids=["maniskill", "overcooked"])
def test_errors_are_causal_and_feed_the_recursion(info, tmp_path):
    """e_t compares the prediction made at t-1 with a^c_{t-1}; s_t is P(1 <= r_t <= k) of the
    recursion over exactly those standardised errors (never the constant P(r_t = 0))."""
    det = build(info, tmp_path, short_run=4, transform="log")
    with torch.no_grad():
        det.model.error_mean.fill_(-0.5)
        det.model.error_std.fill_(0.7)
    obs, prev = episode(info, 60)
    outs = stream(det, obs, prev)
    runs = RunLengthPosterior(0.01, NormalGamma(), 300)
    assert outs[0].switch_prob == 0.0 and outs[0].internals == {}
    for t in range(1, len(obs)):
        pred = outs[t - 1].action_pred
        if info.action_kind == "discrete":
            target = np.eye(info.action_dim)[prev[t]]
        else:
            target = prev[t]
        e = np.linalg.norm(pred - target)
        assert abs(outs[t].internals["error"] - e) < 1e-5
        x = (np.log(e + 1e-3) + 0.5) / 0.7
        assert abs(outs[t].internals["x"] - x) < 1e-4
        runs.update(outs[t].internals["x"])
        assert abs(outs[t].switch_prob - runs.short_run_mass(4)) < 1e-12
    s = np.array([o.switch_prob for o in outs])
    assert det.warmup == 5 and np.all(s[1:5] > 0.98)  # no long run is possible yet
    if info.action_kind == "continuous":  # a jump in the partner's actions is found at once
        prev[30:] += 10.0
        s = np.array([o.switch_prob for o in stream(det, obs, prev)])
        assert s[30:33].max() > 0.5 > s[det.warmup : 30].max()


def test_streaming_is_deterministic_and_matches_full_forward(tmp_path):
    det = build(MANISKILL, tmp_path)
    obs, prev = episode(MANISKILL, 40, seed=3)
    a = np.array([o.switch_prob for o in stream(det, obs, prev)])
    b = np.array([o.switch_prob for o in stream(det, obs, prev)])
    np.testing.assert_array_equal(a, b)
    full = det.forward_episodes(obs[None], prev[None])
    s_full = torch.sigmoid(full.switch_logits[0].double()).numpy()
    assert np.abs(s_full - a).max() < 1e-5


@pytest.mark.parametrize("mode", ["stream", "window"])
def test_causal_in_both_modes(mode, tmp_path):
    """Perturbing observations and partner actions after step 20 leaves steps 0..20 as they
    were (window mode re-runs the last T = 8 steps, so the buffer must not look ahead)."""
    det = build(MANISKILL, tmp_path, mode=mode, window=8)
    obs, prev = episode(MANISKILL, 40)
    obs2, prev2 = obs.copy(), prev.copy()
    obs2[21:] += 5.0
    prev2[21:] -= 3.0
    a, b = stream(det, obs, prev), stream(det, obs2, prev2)
    for x, y in zip(a[:21], b[:21], strict=True):
        assert x.switch_prob == y.switch_prob
        np.testing.assert_array_equal(x.type_probs, y.type_probs)
        np.testing.assert_array_equal(x.action_pred, y.action_pred)
    assert any(not np.array_equal(x.action_pred, y.action_pred) for x, y in zip(a[21:], b[21:],
                                                                                strict=True))


def synthetic_splits(info, n=6, horizon=30, seed=0):
    """Random arrays shaped like an EpisodeSet (fitting plumbing only; no domain behaviour)."""
    from regime.core.dataset import EpisodeSet, Splits

    def one(offset):
        rng = np.random.default_rng(seed + offset)
        obs = rng.normal(size=(n, horizon, info.obs_dim)).astype(np.float32)
        actions = rng.normal(size=(n, horizon, info.action_dim)).astype(np.float32)
        ts = np.full(n, horizon // 2)
        types = (np.arange(horizon)[None] >= ts[:, None]).astype(np.int64)
        return EpisodeSet(info, obs, actions, types, ts, ts[:, None], np.arange(n) + offset,
                          ["helper->competitor"] * n)

    return Splits(one(0), one(100))


def test_fit_is_deterministic_and_standardises_validation_errors(tmp_path):
    splits = synthetic_splits(MANISKILL)
    weights = []
    for rep in range(2):
        torch.manual_seed(0)  # the state backbone initialises from the global generator
        cls = REGISTRY.get("detector", "bocpd")
        det = cls(cls.Config(epochs=2), MANISKILL)
        backbone = REGISTRY.get("backbone", "state-mlp")
        ctx = FitContext(0, {"batch_size": 4, "window": 50}, backbone(backbone.Config(epochs=1),
                         MANISKILL), tmp_path / str(rep), MANISKILL)
        det.fit(splits, ctx)
        weights.append(det.model.state_dict())
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    val = splits.val
    full = det.forward_episodes(val.obs, val.previous_actions())
    pred = full.action[:, :-1].numpy()
    e = np.linalg.norm(pred - val.actions[:, :-1], axis=-1)
    x = (e - float(det.model.error_mean)) / float(det.model.error_std)
    assert abs(x.mean()) < 1e-5 and abs(x.std() - 1) < 1e-4
