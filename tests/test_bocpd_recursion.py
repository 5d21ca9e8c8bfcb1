"""BOCPD recursion: the package oracle, truncation, and a switch signal that is not constant."""

from functools import partial

import numpy as np
import pytest
from bayesian_changepoint_detection.online_changepoint_detection import (
    StudentT,
    constant_hazard,
    online_changepoint_detection,
)

from regime.plugins.bocpd.recursion import NormalGamma, RunLengthPosterior


def _series(seed: int, shift_at: int = 60, n: int = 120, delta: float = 3.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 1.0, n)
    x[shift_at:] += delta
    return x


@pytest.mark.parametrize(
    "prior", [NormalGamma(), NormalGamma(mu=0.5, kappa=2.0, alpha=3.0, beta=0.5)]
)
def test_matches_package_recursion(prior):
    x = _series(0)
    lam = 100.0
    oracle, _ = online_changepoint_detection(
        x, partial(constant_hazard, lam), StudentT(prior.alpha, prior.beta, prior.kappa, prior.mu)
    )
    rl = RunLengthPosterior(1.0 / lam, prior, max_run=len(x) + 1)
    for t, v in enumerate(x):
        p = rl.update(v)
        np.testing.assert_allclose(p, oracle[: t + 2, t + 1], atol=1e-12, rtol=0)


def test_truncation_keeps_mass_and_barely_moves_the_signal():
    x = _series(1, n=200, shift_at=150)
    full = RunLengthPosterior(0.01, NormalGamma(), max_run=1000)
    cut = RunLengthPosterior(0.01, NormalGamma(), max_run=60)
    gaps = []
    for v in x:
        full.update(v)
        p = cut.update(v)
        assert len(p) <= 61
        assert abs(p.sum() - 1.0) < 1e-12
        gaps.append(abs(full.short_run_mass(5) - cut.short_run_mass(5)))
    assert max(gaps) < 0.25 and np.mean(gaps) < 0.01


def test_changepoint_mass_is_the_hazard_so_short_runs_are_used():
    """P(r_t = 0) == H at every step: the audited faulty signal. Ours must move."""
    x = _series(2)
    rl = RunLengthPosterior(0.01, NormalGamma(), max_run=300)
    r0, short = [], []
    for v in x:
        p = rl.update(v)
        r0.append(p[0])
        short.append(rl.short_run_mass(5))
    np.testing.assert_allclose(r0, 0.01, rtol=1e-10)
    assert np.ptp(short[10:]) > 0.5


@pytest.mark.parametrize("seed", range(5))
def test_responds_to_a_mean_shift(seed):
    shift = 60
    x = _series(seed, shift_at=shift)
    rl = RunLengthPosterior(0.01, NormalGamma(), max_run=300)
    s = np.array([(rl.update(v), rl.short_run_mass(5))[1] for v in x])
    peak = int(np.argmax(s[10:])) + 10
    assert shift <= peak <= shift + 5
    assert s[peak] > 0.5
    quiet = np.r_[s[10:shift], s[shift + 10 :]]
    assert np.quantile(quiet, 0.9) < 0.2
