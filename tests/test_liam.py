"""LIAM: size, an encoder that reads only the ego's observations, and the reconstruction loss."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from regime import DomainInfo
from regime.core.fitting import FitContext
from regime.core.interfaces import EpisodeContext
from regime.core.registry import load_registry

REGISTRY = load_registry()
MANISKILL = DomainInfo("maniskill-shape", 48, "continuous", 4,
                       ("helper", "competitor", "blocker", "passive"), ("s",), {}, 0.05)
OVERCOOKED = DomainInfo("overcooked-shape", 192, "discrete", 6,
                        ("cooperative", "erratic", "lazy", "reliable", "saboteur"), ("s",), {}, 0.2)
TARGET = 215_000  # paper Table "Inference": LIAM 215K


def build(info, tmp_path, **params):
    cls = REGISTRY.get("detector", "liam")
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
    assert abs(build(info, tmp_path).parameter_count() / TARGET - 1) <= 0.10


@pytest.mark.parametrize("use_prev", [False, True])
def test_encoder_reads_the_partner_actions_only_when_asked(use_prev, tmp_path):
    det = build(OVERCOOKED, tmp_path, use_prev=use_prev)
    obs, prev = episode(OVERCOOKED, 30)
    other = (prev + 1) % OVERCOOKED.action_dim
    a, b = stream(det, obs, prev), stream(det, obs, other)
    same = all(np.array_equal(x.embedding, y.embedding) for x, y in zip(a, b, strict=True))
    assert same != use_prev


def test_reconstruction_loss_trains_the_decoder_on_the_next_features(tmp_path):
    det = build(MANISKILL, tmp_path, recon_weight=0.5)
    model = det.model
    z = torch.randn(2, 12, 64)
    prev = torch.zeros(2, 12, 5)
    model.train()
    out = model(z, prev, torch.zeros(2, 12, dtype=torch.long))
    recon = model.obs_decoder(out.embedding[:, :-1])
    expected = 0.5 * torch.nn.functional.mse_loss(recon, z[:, 1:])
    assert torch.allclose(out.extra_loss["recon"], expected)
    out.extra_loss["recon"].backward()
    assert model.obs_decoder[0].weight.grad.abs().sum() > 0
    assert model.encoder.weight_ih_l0.grad.abs().sum() > 0  # it shapes the latent
    model.eval()
    assert model(z, prev).extra_loss == {}  # inference never needs future features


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


def fit_twice(name, info, tmp_path):
    splits = synthetic_splits(info)
    dets = []
    for rep in range(2):
        torch.manual_seed(0)  # the state backbone initialises from the global generator
        cls = REGISTRY.get("detector", name)
        det = cls(cls.Config(epochs=2), info)
        backbone = REGISTRY.get("backbone", "state-mlp")
        ctx = FitContext(0, {"batch_size": 4, "window": 50}, backbone(backbone.Config(epochs=1),
                         info), tmp_path / str(rep), info)
        det.fit(splits, ctx)
        dets.append(det)
    a, b = (d.model.state_dict() for d in dets)
    assert all(torch.equal(a[k], b[k]) for k in a)
    return dets[0], splits


def test_fit_is_deterministic(tmp_path):
    det, _ = fit_twice("liam", MANISKILL, tmp_path)
    assert det.history["train_loss"]  # trained through the shared loop
