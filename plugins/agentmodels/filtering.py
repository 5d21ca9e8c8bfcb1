"""Filters over a partner's discrete type under a sticky Markov switch (pure NumPy).

Model: theta_0 ~ prior; theta_t = theta_{t-1} with probability 1 - rho, else a uniformly
drawn other type; action a_t ~ p(a | history, theta_t). `forward` is the exact K-type HMM
filter; `TypeParticleFilter` is the particle filter of BToM (paper Sec. "Baselines": 100
particles) with the fully adapted proposal (each particle's next type is drawn from
T(theta, .) * likelihood, which K discrete types make exact) and systematic resampling. Both
report the posterior that the type changed at the latest step; the particle filter reports it
and the type posterior Rao-Blackwellised over the proposal, which removes the sampling noise
of counting the rare particles that jumped.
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


def forward_step(
    alpha: np.ndarray, loglik: np.ndarray, trans: np.ndarray
) -> tuple[np.ndarray, float]:
    """One exact step from p(theta_{t-1} | a_0..a_{t-1}): the new posterior and the
    probability that the type changed at this transition."""
    joint = alpha[:, None] * trans * _normalised_lik(loglik)[None, :]  # (previous, current)
    joint /= joint.sum()
    return joint.sum(axis=0), 1.0 - float(np.trace(joint))


def forward(
    loglik: np.ndarray, rho: float, prior: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Exact filter over T steps of (T, K) log-likelihoods.

    Returns p(theta_t | a_0..a_t) as (T, K) and P(theta_t != theta_{t-1} | a_0..a_t) as (T,)
    (0 at t = 0).
    """
    steps, k = loglik.shape
    trans = transition_matrix(k, rho)
    alpha = np.full(k, 1.0 / k) if prior is None else np.asarray(prior, float)
    alpha = alpha * _normalised_lik(loglik[0])
    post = np.zeros((steps, k))
    switch = np.zeros(steps)
    post[0] = alpha = alpha / alpha.sum()
    for t in range(1, steps):
        alpha, switch[t] = forward_step(alpha, loglik[t], trans)
        post[t] = alpha
    return post, switch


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
        prior: np.ndarray | None = None,
        ess_fraction: float = 0.5,
    ) -> None:
        self.k = n_types
        self.n = n_particles
        self.trans = transition_matrix(n_types, rho)
        self.prior = np.full(n_types, 1.0 / n_types) if prior is None else np.asarray(prior)
        self.rng = rng
        self.ess_fraction = ess_fraction
        self.types: np.ndarray | None = None  # None until the first action is seen
        self.weights = np.full(n_particles, 1.0 / n_particles)

    def update(self, loglik: np.ndarray) -> tuple[np.ndarray, float]:
        """Absorb one action's per-type log-likelihoods; returns (posterior, switch prob)."""
        lik = _normalised_lik(np.asarray(loglik, float))
        if self.types is None:  # theta_0 ~ prior: every particle's proposal is the prior
            proposal = np.broadcast_to(self.prior * lik, (self.n, self.k))
            stay = np.zeros(self.n)
        else:
            proposal = self.trans[self.types] * lik[None, :]
            stay = proposal[np.arange(self.n), self.types]
        mass = proposal.sum(axis=1)
        q = proposal / mass[:, None]
        w = self.weights * mass
        w /= w.sum()
        posterior = w @ q
        switch = 0.0 if self.types is None else float(w @ (1.0 - stay / mass))
        if 1.0 / np.sum(w**2) < self.ess_fraction * self.n:
            ancestors = systematic_resample(w, self.rng)
            w = np.full(self.n, 1.0 / self.n)
        else:
            ancestors = np.arange(self.n)
        cdf = np.cumsum(q[ancestors], axis=1)
        u = self.rng.random(self.n)[:, None]
        self.types = np.minimum((u > cdf).sum(axis=1), self.k - 1)
        self.weights = w
        return posterior, switch

    def predictive(self, posterior: np.ndarray) -> np.ndarray:
        """p(theta_{t+1} | a_0..a_t): one transition applied to a filtered posterior."""
        return posterior @ self.trans
