"""Helpers the detector tests share, on top of regime's conformance kit
(core/conformance.py, which `regime audit` and regime.testing run too).

Synthetic arrays here exercise plumbing only (shapes, causality, determinism); behaviour on
real domains is tested with real episodes (test_detector_contract.py, the domain tests).
"""

from __future__ import annotations

import numpy as np
import torch

from regime import DomainInfo
from regime.core import conformance
from regime.core.registry import load_registry

REGISTRY = load_registry()
TRAINING = {"window": 50}  # the paper's T, as the latency benchmark builds
# the built-in domains' shapes (obs, actions, partner types), for parameter counts and streaming
MANISKILL = DomainInfo("maniskill-shape", 48, "continuous", 4,
                       ("helper", "competitor", "blocker", "passive"), ("s",), {}, 0.05)
OVERCOOKED = DomainInfo("overcooked-shape", 192, "discrete", 6,
                        ("cooperative", "erratic", "lazy", "reliable", "saboteur"), ("s",), {}, 0.2)
synthetic_splits = conformance.synthetic_splits


def build_untrained(name: str, info: DomainInfo, tmp_path, **params):
    """A learned detector with seeded, untrained weights."""
    return conformance.Subject(REGISTRY, name, params, info, "untrained", tmp_path,
                               training=dict(TRAINING)).build()


def random_episode(info: DomainInfo, steps: int, seed: int = 0):
    """Observations and previous partner actions of the domain's shapes."""
    (episode,) = conformance.episodes_of(conformance.synthetic_set(info, 1, steps, seed), 1)
    return episode.obs, episode.prev


def stream(det, obs, prev, seed: int = 0):
    """Outputs of one streamed episode (no action at t = 0, no Truth)."""
    episode = conformance.Episode(obs, prev, np.zeros(len(obs), dtype=np.int64), 0, seed)
    return conformance.stream(det, episode, [None] * len(obs))


def fit_twice(name: str, info: DomainInfo, tmp_path):
    """Fit the same detector twice from scratch (no global seeding) and check the weights
    are identical; returns the first fit and its data."""
    subject = conformance.Subject(REGISTRY, name, {"epochs": 2}, info, "fitted", tmp_path,
                                  training={"batch_size": 4, **TRAINING})
    first, second = subject.build(tag="a"), subject.build(tag="b")
    a, b = first.model.state_dict(), second.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    return first, subject.splits
