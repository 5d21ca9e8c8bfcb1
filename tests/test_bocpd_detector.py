"""BOCPD as a detector: size, and that s_t is the recursion over the GRU's causal errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from kit import (
    MANISKILL,
    OVERCOOKED,
    REGISTRY,
    build_untrained,
    random_episode,
    stream,
    synthetic_splits,
)

from regime.core.fitting import FitContext
from regime.plugins.bocpd.recursion import NormalGamma, RunLengthPosterior

TARGET = 226_000  # paper Table "Inference": BOCPD 226K


def build(info, tmp_path, **params):
    return build_untrained("bocpd", info, tmp_path, **params)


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
    obs, prev = random_episode(info, 60)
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
    obs, prev = random_episode(MANISKILL, 40, seed=3)
    a = np.array([o.switch_prob for o in stream(det, obs, prev)])
    b = np.array([o.switch_prob for o in stream(det, obs, prev)])
    np.testing.assert_array_equal(a, b)
    full = det.forward_episodes(obs[None], prev[None])
    s_full = torch.sigmoid(full.switch_logits[0].double()).numpy()
    assert np.abs(s_full - a).max() < 1e-5
    outs = stream(det, obs, prev)
    for field, expected in [("type_probs", full.type_logits[0].softmax(-1)),
                            ("action_pred", full.action[0]), ("embedding", full.embedding[0])]:
        got = np.stack([getattr(o, field) for o in outs])
        assert np.abs(expected.numpy() - got).max() < 1e-5, field




def test_fit_is_deterministic_and_standardises_validation_errors(tmp_path):
    splits = synthetic_splits(MANISKILL)
    weights = []
    for rep in range(2):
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
