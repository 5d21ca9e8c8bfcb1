"""LIAM: size, an encoder that reads a^c_{t-1} (unless told not to), the reconstruction loss."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from kit import MANISKILL, OVERCOOKED, build_untrained, fit_twice, random_episode, stream

TARGET = 215_000  # paper Table "Inference": LIAM 215K


def build(info, tmp_path, **params):
    return build_untrained("liam", info, tmp_path, **params)


@pytest.mark.parametrize("info", [MANISKILL, OVERCOOKED], ids=["maniskill", "overcooked"])
def test_parameter_count_within_ten_percent_of_the_paper(info, tmp_path):
    assert abs(build(info, tmp_path).parameter_count() / TARGET - 1) <= 0.10


@pytest.mark.parametrize(("params", "reads"), [({}, True), ({"use_prev": False}, False)],
                         ids=["default", "z-only"])
def test_encoder_reads_the_partner_actions_unless_told_not_to(params, reads, tmp_path):
    """By default LIAM sees a^c_{t-1} like every learned baseline; use_prev: false is the
    old z_t-only input."""
    det = build(OVERCOOKED, tmp_path, **params)
    obs, prev = random_episode(OVERCOOKED, 30)
    other = (prev + 1) % OVERCOOKED.action_dim
    a, b = stream(det, obs, prev), stream(det, obs, other)
    same = all(np.array_equal(x.embedding, y.embedding) for x, y in zip(a, b, strict=True))
    assert same != reads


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




def test_fit_is_deterministic(tmp_path):
    det, _ = fit_twice("liam", MANISKILL, tmp_path)
    assert det.history["train_loss"]  # trained through the shared loop
