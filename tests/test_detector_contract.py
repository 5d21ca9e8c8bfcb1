"""The contract every registered detector meets, checked on a tiny real Overcooked dataset:
causality (perturbing inputs after t leaves outputs up to t unchanged), no label access
(unprivileged detectors never get Truth, and shuffling the types changes nothing), a
save/load round trip and the checkpoint cache, and streaming = full-sequence forward."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from regime.core.dataset import Splits, generate
from regime.core.episode import truth_at
from regime.core.factory import make_environment
from regime.core.fitting import FitContext
from regime.core.interfaces import EpisodeContext
from regime.core.matrix import DetectorEntry, DomainEntry, Matrix, resolve_domain
from regime.core.registry import load_registry
from regime.core.training import LearnedDetector, encode_backbone

pytestmark = pytest.mark.slow  # real-domain data and every registered detector (~1-3 min)

REGISTRY = load_registry()
DETECTORS = sorted(REGISTRY.names("detector"))
TRAINING = {"epochs": 1, "batch_size": 8, "lr": 1e-3, "weight_decay": 1e-4,
            "lambda_type": 1.0, "lambda_switch": 2.0, "window": 16}
CUT = 30  # causality: inputs after this step are perturbed


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    """8 training and 4 validation Overcooked episodes of 60 steps (cached under tmp)."""
    if "overcooked" not in REGISTRY.names("domain"):
        pytest.skip("the overcooked domain plugin is not installed")
    old = os.environ.get("REGIME_CACHE")
    os.environ["REGIME_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    try:
        matrix = Matrix(
            name="contract", seeds=[0], episodes_per_seed=1, horizon=60,
            domains=[DomainEntry(name="overcooked", protocol="v1")],
            detectors=[DetectorEntry(name="no-detect")],
        )
        spec = resolve_domain(matrix, matrix.domains[0], REGISTRY)
        env = make_environment(spec, REGISTRY)
        splits = Splits(generate(env, spec, 0, "train", 8), generate(env, spec, 0, "val", 4))
    finally:
        if old is None:
            os.environ.pop("REGIME_CACHE")
        else:
            os.environ["REGIME_CACHE"] = old
    return splits, tmp_path_factory.mktemp("checkpoints")


def tiny(name: str):
    cls = REGISTRY.get("detector", name)
    fields = cls.Config.model_fields
    return cls, cls.Config(**({"epochs": 1} if "epochs" in fields else {}))


def context(splits: Splits, cache, seed: int = 0) -> FitContext:
    backbone_cls = REGISTRY.get("backbone", "state-mlp")
    backbone = backbone_cls(backbone_cls.Config(epochs=1), splits.train.domain)
    return FitContext(seed, dict(TRAINING), backbone, cache, splits.train.domain)


_FITTED: dict = {}


def fitted(name: str, real):
    """One fit per detector for the whole module (tests reset before streaming)."""
    if name not in _FITTED:
        splits, cache = real
        cls, config = tiny(name)
        det = cls(config, splits.train.domain)
        det.fit(splits, context(splits, cache))
        _FITTED[name] = det
    return _FITTED[name]


def stream(det, obs, prev, types, names) -> list:
    """One episode fed as the runner feeds it (Truth only for privileged detectors)."""
    det.reset(EpisodeContext(det.domain, len(obs), 0))
    outs = []
    for t in range(len(obs)):
        truth = truth_at(det, lambda step: names[int(types[step])], t)
        outs.append(det.step(obs[t], None if t == 0 else prev[t], truth))
    return outs


def same(a, b, atol: float = 0.0) -> bool:
    fields = [(a.switch_prob, b.switch_prob), (a.type_probs, b.type_probs)]
    if a.action_pred is not None or b.action_pred is not None:
        fields.append((a.action_pred, b.action_pred))
    return all(np.allclose(x, y, atol=atol, rtol=0) for x, y in fields)


def episode(splits: Splits, n: int = 0):
    data = splits.val
    return data.obs[n], data.previous_actions()[n], data.types[n]


@pytest.mark.parametrize("name", DETECTORS)
def test_causal(name, real):
    det = fitted(name, real)
    splits = real[0]
    obs, prev, types = episode(splits)
    names = splits.val.domain.partner_types
    base = stream(det, obs, prev, types, names)
    rng = np.random.default_rng(0)
    obs2, prev2, types2 = obs.copy(), prev.copy(), types.copy()
    obs2[CUT + 1 :] += rng.normal(size=obs2[CUT + 1 :].shape).astype(obs.dtype) * 3
    prev2[CUT + 1 :] = rng.integers(0, splits.val.domain.action_dim, prev2[CUT + 1 :].shape)
    types2[CUT + 1 :] = (types2[CUT + 1 :] + 1) % len(names)
    perturbed = stream(det, obs2, prev2, types2, names)
    assert all(same(a, b) for a, b in zip(base[: CUT + 1], perturbed[: CUT + 1], strict=True))
    # the perturbation is seen afterwards, so the check is not vacuous for input-driven models
    if type(det).learned:
        assert not all(same(a, b) for a, b in zip(base[CUT + 1 :], perturbed[CUT + 1 :],
                                                  strict=True))


@pytest.mark.parametrize("name", DETECTORS)
def test_no_label_access(name, real):
    cls, _ = tiny(name)
    if cls.privileged:
        pytest.skip("privileged detectors receive Truth by design")
    det = fitted(name, real)
    splits = real[0]
    obs, prev, types = episode(splits)
    names = splits.val.domain.partner_types
    shuffled = np.random.default_rng(1).permutation(types)
    a = stream(det, obs, prev, types, names)
    b = stream(det, obs, prev, shuffled, names)
    assert all(same(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("name", DETECTORS)
def test_model_ignores_labels_in_eval_mode(name, real):
    """Random labels or none reach the model's forward in eval mode: identical outputs."""
    det = fitted(name, real)
    if not isinstance(det, LearnedDetector):
        pytest.skip("no sequence model")
    obs, prev, types = episode(real[0])
    first = np.zeros((1, len(obs)), dtype=bool)
    first[:, 0] = True
    labels = torch.randint(0, len(det.domain.partner_types), (1, len(obs)),
                           generator=torch.Generator().manual_seed(0))
    context = {"context": torch.from_numpy(types[None])} if det.model.privileged else {}
    assert not det.model.training
    with torch.inference_mode():
        z = encode_backbone(det.backbone_module, obs[None])
        p = det.model.io.encode_prev(prev[None], first)
        with_labels = det.model(z, p, labels, **context)
        without = det.model(z, p, None, **context)
    for field in ("action", "type_logits", "switch_logits", "embedding"):
        x, y = getattr(with_labels, field), getattr(without, field)
        assert (x is None and y is None) or torch.equal(x, y), field


@pytest.mark.parametrize("name", DETECTORS)
def test_save_load_and_cache(name, real, tmp_path):
    cls, config = tiny(name)
    if not cls.learned:
        pytest.skip("nothing is fitted")
    splits, cache = real
    det = fitted(name, real)
    obs, prev, types = episode(splits)
    names = splits.val.domain.partner_types
    base = stream(det, obs, prev, types, names)
    det.save(tmp_path / "weights.pt")
    fresh = cls(config, splits.train.domain)
    fresh.init_untrained(context(splits, cache))
    before = stream(fresh, obs, prev, types, names)
    fresh.load(tmp_path / "weights.pt")
    after = stream(fresh, obs, prev, types, names)
    assert not all(same(a, b) for a, b in zip(base, before, strict=True))
    assert all(same(a, b, atol=1e-6) for a, b in zip(base, after, strict=True))
    calls = []
    again = cls(config, splits.train.domain)
    ctx = context(splits, cache)
    ctx.progress = lambda stage, done, total: calls.append(stage)
    again.fit(splits, ctx)  # from the checkpoint cache: no detector training
    assert not [c for c in calls if name in c]
    cached = stream(again, obs, prev, types, names)
    assert all(same(a, b, atol=1e-6) for a, b in zip(base, cached, strict=True))


@pytest.mark.parametrize("name", DETECTORS)
def test_stream_equals_full_forward(name, real):
    det = fitted(name, real)
    if not isinstance(det, LearnedDetector):
        pytest.skip("not a sequence model")
    splits = real[0]
    obs, prev, types = episode(splits)
    names = splits.val.domain.partner_types
    outs = stream(det, obs, prev, types, names)
    full = det.forward_episodes(obs[None], prev[None], types[None])
    s_full = 1 / (1 + np.exp(-full.switch_logits[0].numpy().astype(np.float64)))
    s_stream = np.array([o.switch_prob for o in outs])
    assert np.abs(s_full - s_stream).max() < 1e-5
    p_full = full.type_logits[0].softmax(-1).numpy()
    assert np.abs(p_full - np.stack([o.type_probs for o in outs])).max() < 1e-5
