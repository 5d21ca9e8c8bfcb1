"""BToM's particle filter against the exact K-type forward (HMM) filter."""

import numpy as np

from regime.plugins.agentmodels.filtering import TypeParticleFilter, forward, systematic_resample


def _logliks(seed: int, steps: int = 60, k: int = 4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    true = np.r_[np.zeros(steps // 2, int), np.full(steps - steps // 2, 2)]
    ll = rng.normal(0.0, 1.0, (steps, k))
    ll[np.arange(steps), true] += 2.0
    return ll


def _run(pf: TypeParticleFilter, ll: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    out = [pf.update(row) for row in ll]
    return np.array([p for p, _ in out]), np.array([s for _, s in out])


def test_many_particles_agree_with_exact_filter():
    ll = _logliks(0)
    post, switch = forward(ll, 0.02)
    p, s = _run(TypeParticleFilter(4, 20_000, 0.02, np.random.default_rng(0)), ll)
    assert np.abs(p - post).max() < 0.05
    assert np.abs(s - switch).max() < 0.01
    assert switch[30:34].max() > 5 * np.median(switch[1:])  # the change is visible


def test_hundred_particles_are_exact_in_expectation():
    ll = _logliks(1)
    post, switch = forward(ll, 0.02)
    runs = [
        _run(TypeParticleFilter(4, 100, 0.02, np.random.default_rng(r)), ll) for r in range(150)
    ]
    mean_p = np.mean([p for p, _ in runs], axis=0)
    mean_s = np.mean([s for _, s in runs], axis=0)
    single_err = np.mean([np.abs(p - post).max() for p, _ in runs])
    assert np.abs(mean_p - post).max() < 0.08 < single_err  # averaging removes the MC noise
    assert np.abs(mean_s - switch).max() < 0.02


def test_seeded_filter_is_deterministic():
    ll = _logliks(2)
    a = _run(TypeParticleFilter(4, 100, 0.02, np.random.default_rng(7)), ll)
    b = _run(TypeParticleFilter(4, 100, 0.02, np.random.default_rng(7)), ll)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_systematic_resampling_counts():
    """With weights on the 1/n grid, systematic resampling copies each particle exactly n*w."""
    w = np.array([4, 2, 1, 1, 0, 0, 0, 0]) / 8
    for seed in range(5):
        counts = np.bincount(systematic_resample(w, np.random.default_rng(seed)), minlength=8)
        np.testing.assert_array_equal(counts, [4, 2, 1, 1, 0, 0, 0, 0])


def test_recent_change_matches_the_exact_augmented_filter():
    """P(a change within the last 3 transitions): particle ages against the exact HMM over
    (type, capped age); recent = 1 is the latest-transition posterior."""
    ll = _logliks(3)
    post1, switch1 = forward(ll, 0.02)
    post3, switch3 = forward(ll, 0.02, recent=3)
    np.testing.assert_allclose(post1, post3, atol=1e-12)  # the type posterior is the same
    assert np.all(switch3 >= switch1 - 1e-12)
    assert switch3[29:34].max() > 0.4 > 4 * switch1.max()  # it accumulates the evidence
    pf = TypeParticleFilter(4, 20_000, 0.02, np.random.default_rng(0), recent=3)
    p, s = _run(pf, ll)
    assert np.abs(p - post3).max() < 0.05
    assert np.abs(s - switch3).max() < 0.05
