"""UA-ToM: every pathway reaches the outputs, prototypes learn only in training and are
frozen (label-free) at inference, internals, ablations, streaming parity."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from kit import MANISKILL, OVERCOOKED

from regime.core.fitting import FitContext
from regime.core.interfaces import EpisodeContext
from regime.core.registry import load_registry
from regime.core.training import SequenceData
from regime.plugins.uatom.model import (
    SCALES,
    causal_means,
    error_evidence,
    multiscale_targets,
)

REGISTRY = load_registry()
INFO, DISCRETE = MANISKILL, OVERCOOKED
SMALL = {"d_model": 32, "heads": 4, "attn_window": 6}
ABLATIONS = ["prediction_error", "causal_attention", "selective_ssm", "contrastive_memory",
             "integration_layer"]


def build(info=INFO, seed=0, **params):
    cls = REGISTRY.get("detector", "ua-tom")
    det = cls(cls.Config(**{**SMALL, **params}), info)
    backbone = REGISTRY.get("backbone", "state-mlp")(None, info)
    det.init_untrained(FitContext(seed, {"window": 50}, backbone, None, info))
    return det


def batch(info=INFO, n=3, steps=20, seed=0):
    gen = torch.Generator().manual_seed(seed)
    z = torch.randn(n, steps, 64, generator=gen)
    if info.action_kind == "discrete":
        prev = torch.randint(0, info.action_dim, (n, steps), generator=gen)
        prev[:, 0] = info.action_dim
    else:
        prev = torch.cat([torch.randn(n, steps, 4, generator=gen), torch.zeros(n, steps, 1)], -1)
        prev[:, 0] = 0
        prev[:, 0, -1] = 1
    types = torch.randint(0, len(info.partner_types), (n, steps), generator=gen)
    return z, prev, types


def with_prototypes(model, seed=0):
    """Prototypes as after training, so the memory pathway carries signal."""
    gen = torch.Generator().manual_seed(seed)
    model.prototypes.copy_(torch.randn(model.prototypes.shape, generator=gen))
    model.proto_ready.fill_(1)
    return model


def test_causal_means_over_the_steps_with_evidence():
    e = torch.tensor([[1.0, 3.0, 5.0, 7.0]])
    every = torch.ones(1, 4, dtype=torch.bool)
    assert causal_means(e, 2, every)[0].tolist() == [[1.0, 2.0, 4.0, 6.0]]
    assert causal_means(e, 20, every)[0].tolist() == [[1.0, 2.0, 3.0, 4.0]]
    means, has = causal_means(torch.tensor([[9.0, 3.0, 5.0, 7.0]]), 2,
                              torch.tensor([[False, True, True, True]]))
    assert means.tolist() == [[0.0, 3.0, 4.0, 6.0]] and has.tolist() == [[False, True, True, True]]


@pytest.mark.parametrize("info", [INFO, DISCRETE], ids=["continuous", "discrete"])
def test_a_mid_episode_training_window_sees_the_errors_streaming_computes(info):
    """A training window cut at step 8 of an episode (a^c_7 valid at its start): its e_t and
    multi-scale targets equal what streaming the same inputs computes, step by step; at the
    window's start e is masked (0, as at t = 0), not ||a^c_7|| from a zero-padded prediction."""
    model = with_prototypes(build(info).model)
    z, prev, types = batch(info, n=1, steps=30)
    data = SequenceData(z, prev, torch.zeros(1, 30), types, torch.zeros(1, 30), types)
    start, length = 8, 12
    window = data.take(torch.tensor([0]), torch.tensor([start]), length)
    assert bool(model.io.has_action(window["prev"])[0, 0])  # a real action at the start
    with torch.no_grad():
        full = model(window["z"], window["prev"])
        state, streamed = model.init_state(), []
        for t in range(length):
            out, state = model.step(state, window["z"][:, t], window["prev"][:, t])
            streamed.append(float(out.internals["pred_error"]))
    e = full.internals["pred_error"][0]
    assert e[0] == 0.0 and streamed[0] == 0.0
    assert np.abs(e.numpy() - streamed).max() < 1e-5
    targets, trained = multiscale_targets(e[None], error_evidence(model.io, window["prev"]))
    assert trained[0].tolist() == [False] + [True] * (length - 1)
    for j in range(1, length):
        for i, k in enumerate(SCALES):
            expected = np.mean(streamed[max(1, j - k + 1) : j + 1])
            assert abs(float(targets[0, j, i]) - expected) < 1e-5


@pytest.mark.parametrize("flag", ABLATIONS)
def test_every_pathway_changes_the_outputs(flag):
    full = with_prototypes(build().model)
    ablated = build(**{flag: False}).model
    ablated.load_state_dict(full.state_dict())
    z, prev, _ = batch()
    with torch.no_grad():
        a, b = full(z, prev), ablated(z, prev)
    assert not torch.allclose(a.switch_logits, b.switch_logits, atol=1e-6)
    assert not torch.allclose(a.type_logits, b.type_logits, atol=1e-6)


def test_every_pathway_gets_gradient_from_switch_and_type_outputs():
    model = with_prototypes(build().model)
    model.prototypes.requires_grad_(True)
    z, prev, _ = batch()
    out = model(z, prev)
    (out.switch_logits.sum() + out.type_logits.sum()).backward()
    d = model.d
    grads = {
        "ssm A": model.A_log.grad,
        "ssm Delta": model.x_proj.weight.grad[:d],
        "ssm B": model.x_proj.weight.grad[d : 2 * d],
        "attention": model.q.weight.grad,
        "prediction error": model.err_embed.weight.grad,
        "memory": model.prototypes.grad,
        "gate": model.fuse.weight.grad[d:],
        "action head (via e_t)": model.io.act_out[INFO.name].weight.grad,
    }
    assert all(g is not None and g.abs().sum() > 0 for g in grads.values()), [
        k for k, g in grads.items() if g is None or g.abs().sum() == 0
    ]


def test_prototypes_update_only_in_training_and_ignore_types_at_inference():
    model = build().model
    z, prev, types = batch()
    model.eval()
    with torch.no_grad():
        a = model(z, prev, types)
        b = model(z, prev, types[torch.randperm(len(types))])
        c = model(z, prev, None)
    assert model.proto_ready.sum() == 0
    assert torch.equal(a.switch_logits, b.switch_logits)
    assert torch.equal(a.switch_logits, c.switch_logits)
    model.train()
    out = model(z, prev, types)
    assert model.proto_ready.sum() == len(set(types.flatten().tolist()))
    assert {"proto", "multiscale"} <= set(out.extra_loss)


def test_ablated_losses():
    z, prev, types = batch()
    model = build(prediction_error=False, contrastive_memory=False).model.train()
    model(z, prev, types)  # prototypes ready
    assert model(z, prev, types).extra_loss == {}


def test_no_look_ahead_in_the_full_forward():
    model = with_prototypes(build().model)
    z, prev, _ = batch()
    z2, prev2 = z.clone(), prev.clone()
    z2[:, 11:] += 5
    prev2[:, 11:, :-1] -= 3
    with torch.no_grad():
        a, b = model(z, prev), model(z2, prev2)
    assert torch.equal(a.switch_logits[:, :11], b.switch_logits[:, :11])
    assert torch.equal(a.action[:, :11], b.action[:, :11])
    assert torch.equal(a.internals["pred_error"][:, :11], b.internals["pred_error"][:, :11])
    assert not torch.equal(a.internals["pred_error"][:, 11:], b.internals["pred_error"][:, 11:])


@pytest.mark.parametrize("info", [INFO, DISCRETE], ids=["continuous", "discrete"])
@pytest.mark.parametrize("flags", [{}, {"return_attention": True}]
                         + [{f: False} for f in ABLATIONS])
def test_streaming_equals_full_forward(info, flags):
    det = build(info, **flags)
    with_prototypes(det.model)
    rng = np.random.default_rng(0)
    steps = 15
    obs = rng.normal(size=(steps, info.obs_dim)).astype(np.float32)
    if info.action_kind == "discrete":
        prev = rng.integers(0, info.action_dim, steps)
    else:
        prev = rng.normal(size=(steps, 4)).astype(np.float32)
    det.reset(EpisodeContext(info, steps, 0))
    outs = [det.step(obs[t], None if t == 0 else prev[t]) for t in range(steps)]
    full = det.forward_episodes(obs[None], prev[None])
    assert np.abs(torch.sigmoid(full.switch_logits[0]).numpy()
                  - [o.switch_prob for o in outs]).max() < 1e-5
    for key in ("delta", "belief_update", "pred_error", "gate"):
        stream = [o.internals[key] for o in outs]
        assert np.abs(full.internals[key][0].numpy() - stream).max() < 1e-5
    sims = np.array([o.internals["proto_sim"] for o in outs])
    assert np.abs(full.internals["proto_sim"][0].numpy() - sims).max() < 1e-5
    act = full.action[0].softmax(-1) if info.action_kind == "discrete" else full.action[0]
    for field, expected in [("type_probs", full.type_logits[0].softmax(-1)),
                            ("action_pred", act), ("embedding", full.embedding[0])]:
        got = np.stack([getattr(o, field) for o in outs])
        assert np.abs(expected.numpy() - got).max() < 1e-5, field
    if flags.get("return_attention"):
        # step t's weights over x_{t-W+1..t} equal row t of the banded attention matrix
        for t in (2, steps - 1):
            row = full.internals["attention"][0, t, max(t - 5, 0) : t + 1].numpy()
            assert np.abs(np.array(outs[t].internals["attention"]) - row).max() < 1e-5


def test_internals_are_reported_each_step():
    det = build()
    det.reset(EpisodeContext(INFO, 3, 0))
    out = det.step(np.zeros(48, np.float32), None)
    assert {"delta", "belief_update", "pred_error", "gate", "proto_sim"} <= set(out.internals)
    assert len(out.internals["proto_sim"]) == 4 and out.internals["pred_error"] == 0.0
    assert out.embedding.shape == (SMALL["d_model"],)


def test_cross_domain_streaming_with_a_different_type_set():
    """Trained-domain core on a domain with other shapes and 5 types instead of 4."""
    cls = REGISTRY.get("detector", "ua-tom")
    det = cls(cls.Config(**SMALL, fresh_heads=True), DISCRETE)
    backbone = REGISTRY.get("backbone", "state-mlp")(None, INFO)
    det.init_untrained(FitContext(0, {"window": 50}, backbone, None, INFO))
    for info, action in ((DISCRETE, 2), (INFO, np.zeros(4, np.float32))):
        det.reset(EpisodeContext(info, 4, 0))
        outs = [det.step(np.zeros(info.obs_dim, np.float32), None if t == 0 else action)
                for t in range(4)]
        assert outs[-1].type_probs.shape == (len(info.partner_types),)
        full = det.forward_episodes(np.zeros((1, 4, info.obs_dim), np.float32),
                                    np.stack([action] * 4)[None])
        assert abs(float(torch.sigmoid(full.switch_logits[0, -1])) - outs[-1].switch_prob) < 1e-5
