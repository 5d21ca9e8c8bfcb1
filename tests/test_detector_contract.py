"""The contract every registered detector meets, through regime.testing (the kit a third
party runs on its own plugin): untrained on the synthetic continuous and discrete domains, and
fitted on a tiny real Overcooked dataset (8 training, 4 validation episodes of 60 steps),
probed on 8 fresh ones of another seed."""

from __future__ import annotations

import functools

import pytest

from regime.core.dataset import EpisodeSet, Splits, generate
from regime.core.factory import make_environment
from regime.core.matrix import DetectorEntry, DomainEntry, Matrix, resolve_domain
from regime.core.registry import load_registry
from regime.testing import DetectorConformance

REGISTRY = load_registry()
DETECTORS = sorted(REGISTRY.names("detector"))


class TestUntrained(DetectorConformance):
    detector = DETECTORS
    states = ("untrained",)


@functools.cache
def real_episodes() -> tuple[Splits, EpisodeSet]:
    """Episodes to fit on, and fresh ones (seed 1) the fit never sees."""
    matrix = Matrix(
        name="contract", seeds=[0], episodes_per_seed=1, horizon=60,
        domains=[DomainEntry(name="overcooked", protocol="v1")],
        detectors=[DetectorEntry(name="no-detect")],
    )
    spec = resolve_domain(matrix, matrix.domains[0], REGISTRY)
    env = make_environment(spec, REGISTRY)
    try:
        return (Splits(generate(env, spec, 0, "train", 8), generate(env, spec, 0, "val", 4)),
                generate(env, spec, 1, "train", 8))
    finally:
        env.close()


@pytest.mark.slow  # real episodes and a fit per detector
class TestFittedOnRealEpisodes(DetectorConformance):
    detector = DETECTORS
    domains = ("overcooked",)
    states = ("fitted",)

    def splits(self, domain: str) -> Splits:
        return real_episodes()[0]

    def fresh(self, domain: str) -> EpisodeSet:
        return real_episodes()[1]
