"""Helpers the detector tests share: untrained builds, random inputs, tiny fitted detectors.

Synthetic arrays here exercise plumbing only (shapes, causality, determinism); behaviour on
real domains is tested with real episodes (test_detector_contract.py, the domain tests).
"""

from __future__ import annotations

import numpy as np
import torch

from regime import DomainInfo
from regime.core.dataset import EpisodeSet, Splits
from regime.core.fitting import FitContext
from regime.core.interfaces import EpisodeContext
from regime.core.registry import load_registry

REGISTRY = load_registry()


def build_untrained(name: str, info: DomainInfo, tmp_path, **params):
    """A learned detector with seeded, untrained weights (as the latency benchmark builds)."""
    cls = REGISTRY.get("detector", name)
    det = cls(cls.Config(**params), info)
    backbone = REGISTRY.get("backbone", "state-mlp")(None, info)
    det.init_untrained(FitContext(0, {"window": 50}, backbone, tmp_path, info))
    return det


def random_episode(info: DomainInfo, steps: int, seed: int = 0):
    """Observations and previous partner actions of the domain's shapes."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(steps, info.obs_dim)).astype(np.float32)
    if info.action_kind == "discrete":
        prev = rng.integers(0, info.action_dim, steps)
    else:
        prev = rng.normal(size=(steps, info.action_dim)).astype(np.float32)
    return obs, prev


def stream(det, obs, prev, seed: int = 0):
    """Outputs of one streamed episode (no action at t = 0, as the runner feeds it)."""
    det.reset(EpisodeContext(det.domain, len(obs), seed))
    return [det.step(obs[t], None if t == 0 else prev[t]) for t in range(len(obs))]


def synthetic_splits(info: DomainInfo, n: int = 6, horizon: int = 30, seed: int = 0) -> Splits:
    """Random arrays shaped like an EpisodeSet, one switch at horizon // 2."""

    def one(offset):
        rng = np.random.default_rng(seed + offset)
        obs = rng.normal(size=(n, horizon, info.obs_dim)).astype(np.float32)
        actions = rng.normal(size=(n, horizon, info.action_dim)).astype(np.float32)
        ts = np.full(n, horizon // 2)
        types = (np.arange(horizon)[None] >= ts[:, None]).astype(np.int64)
        return EpisodeSet(info, obs, actions, types, ts, ts[:, None], np.arange(n) + offset,
                          [f"{info.partner_types[0]}->{info.partner_types[1]}"] * n)

    return Splits(one(0), one(100))


def fit_twice(name: str, info: DomainInfo, tmp_path):
    """Fit the same detector twice from scratch (no global seeding) and check the weights
    are identical; returns the first fit and its data."""
    splits = synthetic_splits(info)
    dets = []
    for rep in range(2):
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
