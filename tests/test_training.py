"""The one training pipeline: scan, labels, objective, determinism, checkpoint cache,
cross-domain evaluation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from regime import DomainInfo
from regime.core.dataset import EpisodeSet, Splits
from regime.core.fitting import FitContext
from regime.core.interfaces import EpisodeContext
from regime.core.registry import load_registry
from regime.core.training import (
    linear_scan,
    linear_scan_loop,
    objective,
    sequence_data,
    switch_labels,
)

REGISTRY = load_registry()
TRAINING = {"epochs": 2, "batch_size": 8, "window": 10}


def domain(kind: str = "continuous", obs_dim: int = 12, name: str | None = None) -> DomainInfo:
    types = ("a", "b", "c", "d")
    return DomainInfo(
        name=name or f"synthetic-{kind}", obs_dim=obs_dim, action_kind=kind,
        action_dim=4 if kind == "continuous" else 6, partner_types=types, strategies=("s",),
        strategy_of_type=dict.fromkeys(types, "s"), control_dt=0.05,
    )


def episodes(info: DomainInfo, n: int, horizon: int, seed: int) -> EpisodeSet:
    """A small set whose actions and observations shift with the type after t_s."""
    rng = np.random.default_rng(seed)
    ts = rng.integers(8, horizon - 8, n)
    types = np.zeros((n, horizon), np.int64)
    for i in range(n):
        types[i, ts[i] :] = 1 + i % 3
    obs = (rng.normal(size=(n, horizon, info.obs_dim)) + types[..., None]).astype(np.float32)
    if info.action_kind == "discrete":
        actions = np.where(rng.random((n, horizon)) < 0.7, types, rng.integers(0, 6, (n, horizon)))
    else:
        actions = (rng.normal(size=(n, horizon, 4)) * 0.1 + types[..., None]).astype(np.float32)
    return EpisodeSet(info, obs, actions, types, ts, ts[:, None], np.arange(n), ["a->b"] * n)


def fit_gru(info, cache: Path, seed: int = 0, **params):
    cls = REGISTRY.get("detector", "gru")
    det = cls(cls.Config(hidden=16, **params), info)
    backbone_cls = REGISTRY.get("backbone", "state-mlp")
    backbone = backbone_cls(backbone_cls.Config(epochs=1, hidden=16, out_dim=8), info)
    splits = Splits(episodes(info, 12, 30, 0), episodes(info, 4, 30, 1))
    det.fit(splits, FitContext(seed, dict(TRAINING), backbone, cache, info))
    return det, splits


def test_linear_scan_matches_loop_values_and_gradients():
    gen = torch.Generator().manual_seed(0)
    a = torch.rand(3, 37, 5, generator=gen).requires_grad_()
    u = torch.randn(3, 37, 5, generator=gen).requires_grad_()
    h0 = torch.randn(3, 5, generator=gen)
    fast, slow = linear_scan(a, u, h0), linear_scan_loop(a, u, h0)
    assert torch.allclose(fast, slow, atol=1e-5)
    ga = torch.autograd.grad(fast.sum(), (a, u))
    gb = torch.autograd.grad(slow.sum(), (a, u))
    assert all(torch.allclose(x, y, atol=1e-4) for x, y in zip(ga, gb, strict=True))


def test_switch_labels_mark_the_first_visible_steps():
    labels = switch_labels(np.array([3, 0]), 8, 2)
    assert labels.tolist() == [[0, 0, 0, 0, 1, 1, 0, 0], [0, 1, 1, 0, 0, 0, 0, 0]]
    every = switch_labels(np.array([[1, 5], [4, -1]]), 8, 1)
    assert every.tolist() == [[0, 0, 1, 0, 0, 0, 1, 0], [0, 0, 0, 0, 0, 1, 0, 0]]


def test_objective_is_the_papers_weighted_sum(tmp_path):
    det, splits = fit_gru(domain(), tmp_path)
    data = sequence_data(splits.train, det.backbone_module, det.model.io, 3)
    batch = data.take(torch.arange(4))
    det.model.eval()
    with torch.no_grad():
        loss, parts = objective(det.model, batch, {"lambda_type": 0.5, "lambda_switch": 3.0}, 7.0)
    expected = parts["act"] + 0.5 * parts["type"] + 3.0 * parts["switch"]
    assert float(loss) == pytest.approx(expected, rel=1e-5)


def test_training_is_deterministic_by_seed(tmp_path):
    a, _ = fit_gru(domain(), tmp_path / "a")
    b, _ = fit_gru(domain(), tmp_path / "b")
    c, _ = fit_gru(domain(), tmp_path / "c", seed=1)
    sa, sb, sc = a.model.state_dict(), b.model.state_dict(), c.model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)
    untrained, splits = fit_gru(domain(), tmp_path / "u", epochs=1)
    untrained.init_untrained(FitContext(0, dict(TRAINING), a.backbone, tmp_path, domain()))
    val = sequence_data(splits.val, a.backbone_module, a.model.io, 3)
    batch = val.take(torch.arange(len(val)))
    with torch.no_grad():
        before = objective(untrained.model, batch, TRAINING, a.history["pos_weight"])[0]
        after = objective(a.model, batch, TRAINING, a.history["pos_weight"])[0]
    assert after < before  # training lowers the validation objective


def test_a_fit_draws_from_its_seed_alone_and_leaves_the_global_generator_alone(tmp_path):
    # module initialisers and dropout draw from torch's global generator: a fit seeds it for
    # itself (training.loop.seeded) and gives the caller's state back, so whatever ran before
    # it (another fit, a user's own draws) changes nothing, and nothing after it is steered
    fits = []
    for state in (1, 2):
        torch.manual_seed(state)
        before = torch.random.get_rng_state()
        det, _ = fit_gru(domain(), tmp_path / f"g{state}")
        assert torch.equal(torch.random.get_rng_state(), before)
        fits.append(det.model.state_dict())
    assert all(torch.equal(fits[0][k], fits[1][k]) for k in fits[0])


def test_checkpoints_are_plain_state_dicts_keyed_by_content(tmp_path):
    det, _ = fit_gru(domain(), tmp_path)
    state = torch.load(det.checkpoint, weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in state.values())
    written = det.checkpoint.stat().st_mtime_ns
    again, _ = fit_gru(domain(), tmp_path)
    assert again.checkpoint == det.checkpoint and again.checkpoint.stat().st_mtime_ns == written
    assert again.history == det.history  # loaded with the checkpoint, not trained
    other, _ = fit_gru(domain(), tmp_path, switch_width=5)
    assert other.checkpoint != det.checkpoint
    episodes_mode, _ = fit_gru(domain(), tmp_path, train_on="episodes")
    assert episodes_mode.checkpoint != det.checkpoint and episodes_mode.history["train_loss"]


def test_learning_curves_per_term_change_nothing_and_are_cached(tmp_path):
    cls = REGISTRY.get("detector", "ua-tom")
    info = domain()
    splits = Splits(episodes(info, 12, 30, 0), episodes(info, 4, 30, 1))
    backbone_cls = REGISTRY.get("backbone", "state-mlp")

    def fit(cache: Path, curves: bool):
        det = cls(cls.Config(d_model=16, heads=2), info)
        backbone = backbone_cls(backbone_cls.Config(epochs=1, hidden=16, out_dim=8), info)
        epochs: list[int] = []
        ctx = FitContext(0, dict(TRAINING), backbone, cache, info, curves=curves,
                         progress=lambda stage, done, total: epochs.append(done)
                         if stage == "train ua-tom" else None)
        det.fit(splits, ctx)
        return det, epochs

    plain, trained = fit(tmp_path / "plain", False)
    with_curves, _ = fit(tmp_path / "curves", True)
    a, b = plain.model.state_dict(), with_curves.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)  # prototypes (buffers) included
    terms = with_curves.history["terms"]
    assert trained == [1, 2] and len(terms["train"]) == len(terms["val"]) == 2
    for split in ("train", "val"):
        assert set(terms[split][-1]) == {"act", "type", "switch", "proto", "multiscale",
                                         "total"}
    assert [t["total"] for t in terms["train"]] == pytest.approx(
        with_curves.history["train_loss"])
    assert plain.history["terms"]["val"] == []  # validation curves only when asked
    # the validation terms are the objective of the final weights on validation episodes
    val = sequence_data(splits.val, with_curves.backbone_module, with_curves.model.io, 3)
    probe = with_curves.model.train()
    with torch.no_grad():
        _, parts = objective(probe, val.take(torch.arange(len(val))), TRAINING,
                             with_curves.history["pos_weight"])
    probe.eval()
    assert parts["switch"] == pytest.approx(terms["val"][-1]["switch"], rel=1e-5)
    assert parts["act"] == pytest.approx(terms["val"][-1]["act"], rel=1e-5)
    # cached: the history comes back with the checkpoint; asking for curves a cached fit
    # lacks fits again, to the same weights
    again, trained = fit(tmp_path / "curves", True)
    assert trained == [] and again.history == with_curves.history
    refit, trained = fit(tmp_path / "plain", True)
    assert trained == [1, 2] and len(refit.history["terms"]["val"]) == 2
    c = refit.model.state_dict()
    assert all(torch.equal(a[k], c[k]) for k in a)


def test_window_training_and_window_mode(tmp_path):
    det, splits = fit_gru(domain("discrete"), tmp_path, mode="window")
    assert det.T == TRAINING["window"]
    det.reset(EpisodeContext(det.domain, 30, 0))
    out = [det.step(o, None if t == 0 else int(a), None)
           for t, (o, a) in enumerate(zip(splits.val.obs[0], splits.val.previous_actions()[0],
                                          strict=True))]
    assert len(det.buffer) == TRAINING["window"]
    assert all(np.isclose(o.type_probs.sum(), 1) and o.action_pred.shape == (6,) for o in out)


def test_cross_domain_evaluation_uses_per_domain_parts(tmp_path):
    """Trained on a continuous 12-D domain, evaluated on a discrete 20-D one."""
    train_info, eval_info = domain("continuous"), domain("discrete", obs_dim=20)
    cls = REGISTRY.get("detector", "gru")
    det = cls(cls.Config(hidden=16, fresh_heads=True), eval_info)
    backbone_cls = REGISTRY.get("backbone", "state-mlp")
    backbone = backbone_cls(backbone_cls.Config(epochs=1, out_dim=8), train_info)
    splits = Splits(episodes(train_info, 8, 30, 0), episodes(train_info, 4, 30, 1))
    det.fit(splits, FitContext(0, dict(TRAINING), backbone, tmp_path, train_info))
    target = episodes(eval_info, 1, 30, 2)
    det.reset(EpisodeContext(eval_info, 30, 0))
    outs = [det.step(target.obs[0, t], None if t == 0 else int(target.actions[0, t - 1]))
            for t in range(30)]
    assert all(o.action_pred.shape == (6,) and o.type_probs.shape == (4,) for o in outs)
    # the same detector still streams training-domain episodes (calibration does)
    det.reset(EpisodeContext(train_info, 30, 0))
    out = det.step(splits.val.obs[0, 0], None)
    assert out.action_pred.shape == (4,)
    in_domain = cls(cls.Config(hidden=16), train_info)
    in_domain.init_untrained(FitContext(0, dict(TRAINING), backbone, tmp_path, train_info))
    assert det.parameter_count() == in_domain.parameter_count()  # trained domain's parts only
    assert set(det.model.io.domains) == {train_info.name, eval_info.name}


def test_a_third_party_backbone_that_trains_is_fitted_once(tmp_path):
    # a backbone that says nothing about `fitted` must still be trained (it used to be taken
    # for fitted, its random features silently frozen), and one that sets it is not refitted
    from regime import Backbone
    from regime.core.training.checkpoints import prepare_backbone

    class Counting(Backbone):
        name, out_dim = "counting", 4
        fits = 0

        def fit(self, data, fit):
            Counting.fits += 1
            super().fit(data, fit)

        def module(self):
            return torch.nn.Linear(12, 4)

    info = domain()
    backbone = Counting(None, info)
    context = FitContext(0, dict(TRAINING), backbone, tmp_path, info)
    for _ in range(2):
        prepare_backbone(backbone, episodes(info, 2, 30, 0), context)
    assert Counting.fits == 1 and backbone.fitted
