"""GRU, Transformer, Mamba and Context-Conditioned: sizes, streaming and window mode."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from kit import build_untrained as build

from regime import DomainInfo
from regime.core.episode import truth_at
from regime.core.interfaces import EpisodeContext
from regime.core.training import encode_backbone, visible_types

MANISKILL = DomainInfo("maniskill-shape", 48, "continuous", 4,
                       ("helper", "competitor", "blocker", "passive"), ("s",), {}, 0.05)
OVERCOOKED = DomainInfo("overcooked-shape", 192, "discrete", 6,
                        ("cooperative", "erratic", "lazy", "reliable", "saboteur"), ("s",), {}, 0.2)
# paper Table "Inference" parameter counts
TARGETS = {"gru": 119_000, "transformer": 496_000, "mamba": 261_000,
           "context-conditioned": 259_000, "ua-tom": 992_000}


def inputs(info, steps, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(steps, info.obs_dim)).astype(np.float32)
    if info.action_kind == "discrete":
        prev = rng.integers(0, info.action_dim, steps)
    else:
        prev = rng.normal(size=(steps, info.action_dim)).astype(np.float32)
    types = rng.integers(0, len(info.partner_types), steps)
    return obs, prev, types


def run(det, info, obs, prev, types):
    """Stream an episode as the runner does (Truth from truth_at for privileged detectors)."""
    det.reset(EpisodeContext(info, len(obs), 0))
    type_at = lambda step: info.partner_types[types[step]]  # noqa: E731
    return [det.step(obs[t], None if t == 0 else prev[t], truth_at(det, type_at, t))
            for t in range(len(obs))]


@pytest.mark.parametrize("info", [MANISKILL, OVERCOOKED], ids=["maniskill", "overcooked"])
@pytest.mark.parametrize("name", sorted(TARGETS))
def test_parameter_counts_within_ten_percent_of_the_paper(name, info, tmp_path):
    det = build(name, info, tmp_path)
    assert abs(det.parameter_count() / TARGETS[name] - 1) <= 0.10
    backbone = sum(p.numel() for p in det.backbone_module.parameters())
    assert det.parameter_count() < sum(p.numel() for p in det.model.parameters()) + backbone


@pytest.mark.parametrize("info", [MANISKILL, OVERCOOKED], ids=["maniskill", "overcooked"])
@pytest.mark.parametrize("name", ["gru", "transformer", "mamba", "context-conditioned"])
def test_streaming_equals_full_forward_past_the_attention_window(name, info, tmp_path):
    params = {"attn_window": 6} if name == "transformer" else {}
    det = build(name, info, tmp_path, **params)
    obs, prev, types = inputs(info, 25)
    outs = run(det, info, obs, prev, types)
    full = det.forward_episodes(obs[None], prev[None], types[None])
    s_full = torch.sigmoid(full.switch_logits[0]).numpy()
    assert np.abs(s_full - [o.switch_prob for o in outs]).max() < 1e-5
    act = full.action[0].softmax(-1) if info.action_kind == "discrete" else full.action[0]
    assert np.abs(act.numpy() - np.stack([o.action_pred for o in outs])).max() < 1e-5


@pytest.mark.parametrize("name", ["gru", "transformer", "mamba", "context-conditioned", "ua-tom"])
def test_window_mode_reruns_the_last_T_steps(name, tmp_path):
    info = MANISKILL
    det = build(name, info, tmp_path, mode="window", window=5)
    obs, prev, types = inputs(info, 12)
    outs = run(det, info, obs, prev, types)
    # the last step equals a fresh forward over steps 7..11 (prev at 7 is a real action)
    first = np.zeros((1, 5), dtype=bool)
    with torch.inference_mode():
        z = encode_backbone(det.backbone_module, obs[None, 7:])
        p = det.model.io.encode_prev(prev[None, 7:], first)
        if det.privileged:  # the context Truth carried at steps 7..11
            context = torch.from_numpy(visible_types(types[None], det.truth_delay)[:, 7:])
            last = torch.sigmoid(det.model(z, p, context=context).switch_logits[0, -1])
        else:
            last = torch.sigmoid(det.model(z, p).switch_logits[0, -1])
    assert abs(float(last) - outs[-1].switch_prob) < 1e-5
    stream = build(name, info, tmp_path)
    stream_outs = run(stream, info, obs, prev, types)
    assert abs(stream_outs[-1].switch_prob - outs[-1].switch_prob) > 1e-7  # a different mode


def test_context_conditioned_needs_truth_and_reads_it(tmp_path):
    info = MANISKILL
    det = build("context-conditioned", info, tmp_path)
    obs, prev, types = inputs(info, 6)
    det.reset(EpisodeContext(info, 6, 0))
    with pytest.raises(RuntimeError, match="privileged"):
        det.step(obs[0], None, None)
    a = run(det, info, obs, prev, types)
    b = run(det, info, obs, prev, (types + 1) % 4)
    assert not np.allclose(a[-1].type_probs, b[-1].type_probs)
