"""Filters over a partner's discrete type under a sticky Markov switch (pure NumPy).

Model: theta_0 ~ prior; theta_t = theta_{t-1} with probability 1 - rho, else a uniformly
drawn other type; action a_t ~ p(a | history, theta_t). Both filters report the type
posterior and the probability that the type changed within the last `recent` transitions
(recent = 1: at the latest one).

`forward` / `ExactFilter` are exact: an HMM over (type, steps since the last change, capped at
`recent`). `TypeParticleFilter` is BToM's particle filter (paper Sec. "Baselines": 100
particles): the fully adapted proposal (each particle's next type is drawn from
T(theta, .) * likelihood, exact for K discrete types), systematic resampling, and each
particle's age since its last jump. It reports the type posterior and the latest transition
Rao-Blackwellised over the proposal, which removes the noise of counting rare jumpers.
"""

from __future__ import annotations

import numpy as np


def transition_matrix(k: int, rho: float) -> np.ndarray:
    """Sticky switch: stay with 1 - rho, else move to one of the other k - 1 types."""
    if k == 1:
        return np.ones((1, 1))
    t = np.full((k, k), rho / (k - 1))
    np.fill_diagonal(t, 1.0 - rho)
    return t


def _normalised_lik(loglik: np.ndarray) -> np.ndarray:
    """exp(loglik) up to one constant factor, safe for very negative log-likelihoods."""
    return np.exp(loglik - np.max(loglik))


class ExactFilter:
    """The exact forward filter; `update(loglik)` per observed action."""

    def __init__(
        self, n_types: int, rho: float, recent: int = 1, prior: np.ndarray | None = None
    ) -> None:
        self.trans = transition_matrix(n_types, rho)
        self.recent = recent
        self.prior = np.full(n_types, 1.0 / n_types) if prior is None else np.asarray(prior)
        self.alpha: np.ndarray | None = None  # (K, recent + 1): type x capped age

    def update(self, loglik: np.ndarray) -> tuple[np.ndarray, float]:
        lik = _normalised_lik(np.asarray(loglik, float))
        if self.alpha is None:  # theta_0: no transition yet, so no recent change
            new = np.zeros((len(lik), self.recent + 1))
            new[:, self.recent] = self.prior * lik
        else:
            mass = self.alpha.sum(axis=1)
            new = np.zeros_like(self.alpha)
            off = self.trans.copy()
            np.fill_diagonal(off, 0.0)
            new[:, 0] = mass @ off  # changed at this transition
            stay = self.alpha * np.diag(self.trans)[:, None]
            new[:, 1:] += stay[:, :-1]
            new[:, self.recent] += stay[:, self.recent]
            new *= lik[:, None]
        self.alpha = new / new.sum()
        return self.alpha.sum(axis=1), float(self.alpha[:, : self.recent].sum())


def forward(
    loglik: np.ndarray, rho: float, prior: np.ndarray | None = None, recent: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """ExactFilter over T steps of (T, K) log-likelihoods: p(theta_t | a_0..a_t) as (T, K) and
    P(a change within the last `recent` transitions | a_0..a_t) as (T,)."""
    f = ExactFilter(loglik.shape[1], rho, recent, prior)
    out = [f.update(row) for row in loglik]
    return np.array([p for p, _ in out]), np.array([s for _, s in out])


def systematic_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Ancestor indices: one uniform offset, n evenly spaced positions on the weight CDF."""
    n = len(weights)
    positions = (rng.random() + np.arange(n)) / n
    cdf = np.cumsum(weights)
    cdf[-1] = 1.0
    return np.searchsorted(cdf, positions, side="right")


class TypeParticleFilter:
    """Particles over the partner's type; `update(loglik)` per observed action."""

    def __init__(
        self,
        n_types: int,
        n_particles: int,
        rho: float,
        rng: np.random.Generator,
        recent: int = 1,
        prior: np.ndarray | None = None,
        ess_fraction: float = 0.5,
    ) -> None:
        self.k = n_types
        self.n = n_particles
        self.trans = transition_matrix(n_types, rho)
        self.recent = recent
        self.prior = np.full(n_types, 1.0 / n_types) if prior is None else np.asarray(prior)
        self.rng = rng
        self.ess_fraction = ess_fraction
        self.types: np.ndarray | None = None  # None until the first action is seen
        self.ages = np.full(n_particles, recent)  # steps since each particle's last jump (capped)
        self.weights = np.full(n_particles, 1.0 / n_particles)

    def update(self, loglik: np.ndarray) -> tuple[np.ndarray, float]:
        """Absorb one action's per-type log-likelihoods; returns (posterior, recent change)."""
        lik = _normalised_lik(np.asarray(loglik, float))
        first = self.types is None
        if first:  # theta_0 ~ prior: every particle's proposal is the prior
            proposal = np.broadcast_to(self.prior * lik, (self.n, self.k))
        else:
            proposal = self.trans[self.types] * lik[None, :]
        mass = proposal.sum(axis=1)
        q = proposal / mass[:, None]
        w = self.weights * mass
        w /= w.sum()
        posterior = w @ q
        if first:
            change = 0.0
        else:
            jump = 1.0 - q[np.arange(self.n), self.types]
            change = float(w @ (jump + (1.0 - jump) * (self.ages + 1 < self.recent)))
        if 1.0 / np.sum(w**2) < self.ess_fraction * self.n:
            ancestors = systematic_resample(w, self.rng)
            w = np.full(self.n, 1.0 / self.n)
        else:
            ancestors = np.arange(self.n)
        cdf = np.cumsum(q[ancestors], axis=1)
        u = self.rng.random(self.n)[:, None]
        types = np.minimum((u > cdf).sum(axis=1), self.k - 1)
        if not first:
            jumped = types != self.types[ancestors]
            self.ages = np.where(jumped, 0, np.minimum(self.ages[ancestors] + 1, self.recent))
        self.types = types
        self.weights = w
        return posterior, change
