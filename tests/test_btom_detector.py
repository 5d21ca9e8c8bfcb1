"""BToM as a detector: size, likelihoods, and its filter against the exact forward filter."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from kit import MANISKILL, OVERCOOKED, build_untrained, fit_twice, random_episode, stream
from scipy.stats import norm

from regime.plugins.agentmodels.filtering import forward, transition_matrix

TARGET = 232_000  # paper Table "Inference": BToM 232K


def build(info, tmp_path, **params):
    return build_untrained("btom", info, tmp_path, **params)


@pytest.mark.parametrize("info", [MANISKILL, OVERCOOKED], ids=["maniskill", "overcooked"])
def test_parameter_count_within_ten_percent_of_the_paper(info, tmp_path):
    det = build(info, tmp_path)
    assert abs(det.parameter_count() / TARGET - 1) <= 0.10
    assert det.parameter_count() == sum(p.numel() for p in det.model.parameters())


def test_likelihoods_are_the_per_type_models(tmp_path):
    det = build(MANISKILL, tmp_path)
    model = det.model
    with torch.no_grad():
        model.log_scale.copy_(torch.linspace(-1.0, 0.5, 16).reshape(4, 4))
    mean = torch.randn(4, 4)
    action = torch.randn(4)
    ll = model.loglik(mean, action, 1.0).numpy()
    scale = model.log_scale.exp().numpy()
    expected = norm.logpdf(action.numpy()[None], mean.numpy(), scale).sum(-1)
    np.testing.assert_allclose(ll, expected, rtol=1e-5)
    det = build(OVERCOOKED, tmp_path)
    logits = torch.randn(5, 6)
    ll = det.model.loglik(logits, torch.tensor(2), 0.5).numpy()
    np.testing.assert_allclose(ll, (logits / 0.5).log_softmax(-1)[:, 2].numpy(), rtol=1e-6)


@pytest.mark.parametrize("info", [MANISKILL, OVERCOOKED], ids=["maniskill", "overcooked"])
def test_exact_mode_is_the_forward_filter_over_its_likelihoods(info, tmp_path):
    det = build(info, tmp_path, filter="exact", temperature=0.1, rho=0.05)
    obs, prev = random_episode(info, 50)
    outs = stream(det, obs, prev)
    loglik = np.array([o.internals["loglik"] for o in outs[1:]])
    post, switch = forward(loglik, 0.05, recent=det.config.recent)
    trans = transition_matrix(len(info.partner_types), 0.05)
    np.testing.assert_allclose([o.type_probs for o in outs[1:]], post @ trans, atol=1e-9)
    np.testing.assert_allclose([o.switch_prob for o in outs[1:]], switch, atol=1e-9)
    assert post.max() > 0.6  # the likelihoods are informative, so the check is not vacuous


def test_particles_follow_the_exact_filter(tmp_path):
    obs, prev = random_episode(OVERCOOKED, 40, seed=1)
    exact = stream(build(OVERCOOKED, tmp_path, filter="exact", temperature=0.1, rho=0.05),
                   obs, prev)
    many = stream(build(OVERCOOKED, tmp_path, particles=20_000, temperature=0.1, rho=0.05),
                  obs, prev)
    p_exact = np.array([o.type_probs for o in exact])
    p_many = np.array([o.type_probs for o in many])
    assert np.abs(p_exact - p_many).max() < 0.05
    s_exact = np.array([o.switch_prob for o in exact])
    s_many = np.array([o.switch_prob for o in many])
    assert np.abs(s_exact - s_many).max() < 0.02


def test_streaming_is_seeded_and_outputs_are_distributions(tmp_path):
    det = build(OVERCOOKED, tmp_path, temperature=0.1, rho=0.05)
    obs, prev = random_episode(OVERCOOKED, 40, seed=2)
    a, b = stream(det, obs, prev, seed=5), stream(det, obs, prev, seed=5)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.type_probs, y.type_probs)
        assert x.switch_prob == y.switch_prob
        assert abs(x.type_probs.sum() - 1) < 1e-9 and abs(x.action_pred.sum() - 1) < 1e-6
    other = stream(det, obs, prev, seed=6)  # another episode seed draws other particles
    assert any(not np.array_equal(x.type_probs, y.type_probs) for x, y in zip(a, other,
                                                                              strict=True))




def test_fit_is_deterministic_and_fits_the_gaussian_scale(tmp_path):
    det, splits = fit_twice("btom", MANISKILL, tmp_path)
    train = splits.train
    first = np.zeros(train.types.shape, dtype=bool)
    first[:, 0] = True
    with torch.no_grad():
        z = det.backbone_module(torch.from_numpy(train.obs))
        per_type = det.model.per_type(z, det.model.io.encode_prev(train.previous_actions(), first))
    for k in range(2):  # the synthetic episodes use types 0 and 1
        mask = train.types == k
        resid = train.actions[mask] - per_type[..., k, :].numpy()[mask]
        np.testing.assert_allclose(det.model.log_scale[k].exp().numpy(),
                                   np.sqrt((resid**2).mean(0)), rtol=1e-4)
