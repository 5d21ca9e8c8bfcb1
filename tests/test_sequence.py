"""GRU, Transformer, Mamba and Context-Conditioned: sizes, streaming, window mode, and the
context Context-Conditioned is handed (never the per-step type nor t_s)."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest
import torch
from kit import MANISKILL, OVERCOOKED
from kit import build_untrained as build

from regime import Schedule
from regime.core.episode import truth_at
from regime.core.interfaces import EpisodeContext, Truth
from regime.core.training import encode_backbone, visible_types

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
@pytest.mark.parametrize("name", ["gru", "transformer", "mamba", "context-conditioned", "liam"])
def test_streaming_equals_full_forward_past_the_attention_window(name, info, tmp_path):
    params = {"attn_window": 6} if name == "transformer" else {}
    det = build(name, info, tmp_path, **params)
    for episode in range(2):  # the second after a reset
        obs, prev, types = inputs(info, 25, seed=episode)
        outs = run(det, info, obs, prev, types)
        full = det.forward_episodes(obs[None], prev[None], types[None])
        s_full = torch.sigmoid(full.switch_logits[0]).numpy()
        assert np.abs(s_full - [o.switch_prob for o in outs]).max() < 1e-5
        act = full.action[0].softmax(-1) if info.action_kind == "discrete" else full.action[0]
        probs = full.type_logits[0].softmax(-1)
        for field, expected in [("action_pred", act), ("type_probs", probs),
                                ("embedding", full.embedding[0])]:
            got = np.stack([getattr(o, field) for o in outs])
            assert np.abs(expected.numpy() - got).max() < 1e-5, field
        assert all(o.internals == {} for o in outs)


def old_stream(det, info, obs, prev, types):
    """An episode through the stream step as the framework computed it before its fast path
    (issue 22): inputs through `DomainIO.encode_prev`, outputs through flattened views. The
    fast path must equal it bit for bit."""
    io, model, window = det.model.io, det.model, []
    det.reset(EpisodeContext(info, len(obs), 0))
    type_at = lambda step: info.partner_types[types[step]]  # noqa: E731
    outs = []
    for t in range(len(obs)):
        truth = truth_at(det, type_at, t)
        context = None if truth is None else torch.tensor([info.type_index(truth.partner_type)])
        first = np.array([t == 0])
        action = np.zeros((1,) if io.discrete else (1, info.action_dim), np.float32) if t == 0 \
            else np.asarray(prev[t], dtype=np.int64 if io.discrete else np.float32)[None]
        with torch.inference_mode():
            z = det.backbone_module(torch.from_numpy(np.asarray(obs[t], dtype=np.float32))[None])
            p = io.encode_prev(action, first)
            if det.config.mode == "stream":
                out, det.state = model.step(det.state, z, p, context)
            else:
                window = [*window, (z, p, context)][-det.T:]
                zs, ps = (torch.cat([w[i] for w in window])[None] for i in (0, 1))
                out = model(zs, ps, **({} if context is None else {"context": torch.cat(
                    [w[2] for w in window])[None]}))
                out = type(out)(*(getattr(out, f)[:, -1] for f in ("action", "type_logits",
                                                                   "switch_logits", "embedding")),
                                internals={k: v[:, -1] for k, v in out.internals.items()})
        action_out = out.action.reshape(-1)
        outs.append((
            float(torch.sigmoid(out.switch_logits.reshape(-1)[0])),
            out.type_logits.reshape(-1).softmax(-1).numpy(),
            (action_out.softmax(-1) if io.discrete else action_out).numpy(),
            out.embedding.reshape(-1).numpy(),
            {k: float(v.reshape(-1)[0]) if v.numel() == 1 else v.reshape(-1).tolist()
             for k, v in out.internals.items()},
        ))
    return outs


@pytest.mark.parametrize("mode", ["stream", "window"])
@pytest.mark.parametrize("info", [MANISKILL, OVERCOOKED], ids=["maniskill", "overcooked"])
@pytest.mark.parametrize("name", ["gru", "transformer", "mamba", "context-conditioned", "liam",
                                  "ua-tom"])
def test_stream_step_is_bit_identical_to_the_old_path(name, info, mode, tmp_path):
    params = {"attn_window": 6} if name in ("transformer", "ua-tom") else {}
    if name == "ua-tom":
        params["return_attention"] = mode == "stream"
    det = build(name, info, tmp_path, mode=mode, window=8, **params)
    for episode in range(2):
        obs, prev, types = inputs(info, 20, seed=episode)
        expected = old_stream(det, info, obs, prev, types)
        for t, out in enumerate(run(det, info, obs, prev, types)):
            switch, probs, action, embedding, internals = expected[t]
            assert type(out.switch_prob) is float and out.switch_prob == switch, t
            for got, want in [(out.type_probs, probs), (out.action_pred, action),
                              (out.embedding, embedding)]:
                assert got.dtype == want.dtype and np.array_equal(got, want), t
            assert out.internals == internals, t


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


def test_context_conditioned_needs_truth(tmp_path):
    det = build("context-conditioned", MANISKILL, tmp_path)
    det.reset(EpisodeContext(MANISKILL, 6, 0))
    with pytest.raises(RuntimeError, match="privileged"):
        det.step(np.zeros(MANISKILL.obs_dim, np.float32), None, None)


def test_truth_never_carries_the_switch_time():
    assert [f.name for f in fields(Truth)] == ["partner_type", "t"]


T_S = 9
BEFORE, AFTER, OTHER = "helper", "blocker", "passive"


def types_of(*segments):
    """Per-step type indices of a schedule (type, start), as a (steps,) array."""
    schedule = Schedule(tuple(segments))
    return np.array([MANISKILL.type_index(schedule.type_at(t)) for t in range(20)])


@pytest.mark.parametrize("params", [{}, {"context": "delayed"}, {"context": "delayed", "delay": 3}],
                         ids=["initial", "delayed-1", "delayed-3"])
def test_context_conditioned_outputs_up_to_the_switch_ignore_the_new_type(params, tmp_path):
    det = build("context-conditioned", MANISKILL, tmp_path, **params)
    obs, prev, _ = inputs(MANISKILL, 20)
    a = run(det, MANISKILL, obs, prev, types_of((BEFORE, 0), (AFTER, T_S)))
    b = run(det, MANISKILL, obs, prev, types_of((BEFORE, 0), (OTHER, T_S)))
    same = [np.array_equal(x.type_probs, y.type_probs) and x.switch_prob == y.switch_prob
            for x, y in zip(a, b, strict=True)]
    assert all(same[: T_S + 1])  # a^c_{t_s} is the new type's first action, seen at t_s + 1
    if params:  # delayed: the new type reaches the model `delay` steps after t_s, no earlier
        delay = params.get("delay", 1)
        assert all(same[: T_S + delay]) and not any(same[T_S + delay :])
    else:  # initial: the context is the initial type, whatever happens later
        assert all(same)


def test_context_conditioned_default_ignores_every_per_step_type(tmp_path):
    det = build("context-conditioned", MANISKILL, tmp_path)
    obs, prev, _ = inputs(MANISKILL, 20)
    a = run(det, MANISKILL, obs, prev, types_of((BEFORE, 0), (AFTER, 3), (OTHER, 11)))
    b = run(det, MANISKILL, obs, prev, types_of((BEFORE, 0)))
    c = run(det, MANISKILL, obs, prev, types_of((OTHER, 0)))  # another initial type: read
    assert all(np.array_equal(x.type_probs, y.type_probs) for x, y in zip(a, b, strict=True))
    assert not np.allclose(a[-1].type_probs, c[-1].type_probs)


def test_training_context_is_what_truth_carries(tmp_path):
    """The context tensors the model trains on are the types truth_at hands it live."""
    names = MANISKILL.partner_types
    schedule = Schedule(((BEFORE, 0), (AFTER, T_S)))
    types = types_of((BEFORE, 0), (AFTER, T_S))[None]
    for params in ({}, {"context": "delayed", "delay": 2}):
        det = build("context-conditioned", MANISKILL, tmp_path, **params)
        live = [names.index(truth_at(det, schedule.type_at, t).partner_type) for t in range(20)]
        assert visible_types(types, det.truth_delay)[0].tolist() == live


def test_context_conditioned_in_the_episode_loop_cannot_see_the_new_type_early(tmp_path):
    """Real Overcooked episodes that differ only in the type after t_s: the detector's outputs
    up to t_s are identical (the loop hands Truth through truth_at)."""
    from regime.core.episode import run_episode
    from regime.core.factory import make_adapter, make_environment
    from regime.core.registry import load_registry

    registry = load_registry()
    partners = sorted(registry.names("partner", domain="overcooked"))
    env = make_environment({"name": "overcooked", "partners": partners,
                            "options": {"layout": "cramped_room"}}, registry)
    try:
        det = build("context-conditioned", env.info, tmp_path, context="delayed")
        adapter = make_adapter({"name": "belief", "params": {}}, registry, env.info)
        traces = [run_episode(env, Schedule((("cooperative", 0), (after, T_S))), 5, 20,
                              detector=det, adapter=adapter)
                  for after in ("lazy", "saboteur")]
    finally:
        env.close()
    a, b = (t.outputs for t in traces)
    assert all(np.array_equal(x.type_probs, y.type_probs) for x, y in zip(a[: T_S + 1],
                                                                          b[: T_S + 1],
                                                                          strict=True))
    assert not all(np.array_equal(x.type_probs, y.type_probs) for x, y in zip(a, b, strict=True))


def test_mamba_stepwise_scan_is_mambapys_selective_scan():
    """The CPU scan Mamba trains with (plugins/sequence/scan.py) gives mambapy's parallel
    scan's outputs and gradients (to float32 rounding), and its hand-written backward passes
    a float64 gradient check."""
    from mambapy.mamba import Mamba, MambaConfig

    from regime.plugins.sequence.scan import _Scan, selective_scan

    gen = torch.Generator().manual_seed(0)
    b, steps, inner, state = 2, 6, 3, 4
    args = (torch.randn(b, steps, inner, generator=gen),
            torch.rand(b, steps, inner, generator=gen) + 0.1,
            -torch.rand(inner, state, generator=gen) - 0.1,
            torch.randn(b, steps, state, generator=gen),
            torch.randn(b, steps, state, generator=gen))
    assert torch.autograd.gradcheck(_Scan.apply, [a.double().requires_grad_() for a in args])
    outputs, grads = [], []
    for ours in (False, True):
        torch.manual_seed(0)
        mamba = Mamba(MambaConfig(d_model=16, n_layers=2, d_state=8, pscan=True))
        if ours:
            for layer in mamba.layers:
                layer.mixer.selective_scan = selective_scan
        x = torch.randn(3, 21, 16, generator=torch.Generator().manual_seed(1))
        y = mamba(x)
        y.square().mean().backward()
        outputs.append(y.detach())
        grads.append({k: p.grad for k, p in mamba.named_parameters()})
    assert (outputs[0] - outputs[1]).abs().max() < 1e-5
    for name, grad in grads[0].items():
        assert torch.allclose(grad, grads[1][name], rtol=1e-4, atol=1e-6), name
