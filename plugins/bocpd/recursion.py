"""Online Bayesian changepoint detection (Adams & MacKay 2007), streaming, in log space.

The run-length posterior p(r_t | x_1..x_t) follows the paper's Algorithm 1 with a constant
hazard H and a Normal-Gamma prior, so each run length's predictive is a Student-t. Run length
indices follow the paper (and `bayesian-changepoint-detection`): after datum x_t, r = 0 is
"a change happens after x_t" (its mass is always exactly H under a constant hazard, so it
carries no information), and r = 1 is "x_t is the first datum of a new segment".

Truncation keeps at most `max_run + 1` hypotheses: the mass that would grow past `max_run`
is merged into run length `max_run`, which then stands for "r >= max_run" with the
statistics of the last `max_run` data (a sliding-window approximation, O(max_run) per step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import gammaln


@dataclass(frozen=True)
class NormalGamma:
    """Prior over a segment's mean and precision (paper: Student-t observation model)."""

    mu: float = 0.0
    kappa: float = 1.0
    alpha: float = 1.0
    beta: float = 1.0


def _logsumexp(a: np.ndarray) -> float:
    m = float(a.max())
    return m + float(np.log(np.exp(a - m).sum()))


class RunLengthPosterior:
    """Streaming run-length posterior; `update(x)` returns p(r_t | x_1..x_t) as probabilities.

    A run of length r has kappa = kappa0 + r and alpha = alpha0 + r / 2 whatever the data, so
    the Student-t's normalising terms are precomputed per run length; only mu and beta are
    carried. Its log predictive is c_r - log(beta) / 2 - (alpha + 1/2) log(1 + u) with
    u = kappa (x - mu)^2 / (2 beta (kappa + 1)), and the updated beta is beta (1 + u).
    """

    def __init__(self, hazard: float, prior: NormalGamma, max_run: int) -> None:
        if not 0.0 < hazard < 1.0:
            raise ValueError("hazard must lie in (0, 1)")
        self.log_h = np.log(hazard)
        self.log_1mh = np.log1p(-hazard)
        self.prior = prior
        self.max_run = max_run
        r = np.arange(max_run + 1, dtype=float)
        self.kappa = prior.kappa + r
        self.alpha = prior.alpha + 0.5 * r
        self.const = (
            gammaln(self.alpha + 0.5)
            - gammaln(self.alpha)
            - 0.5 * np.log(2.0 * np.pi * (self.kappa + 1.0) / self.kappa)
        )
        self.reset()

    def reset(self) -> None:
        self.log_r = np.zeros(1)  # r = 0 with certainty before any datum
        self.mu = np.array([self.prior.mu])
        self.beta = np.array([self.prior.beta])

    @property
    def probs(self) -> np.ndarray:
        return np.exp(self.log_r)

    def update(self, x: float) -> np.ndarray:
        n = len(self.log_r)
        kappa, alpha = self.kappa[:n], self.alpha[:n]
        d = float(x) - self.mu
        u = kappa * d * d / (2.0 * self.beta * (kappa + 1.0))
        log_pred = self.const[:n] - 0.5 * np.log(self.beta) - (alpha + 0.5) * np.log1p(u)
        joint = self.log_r + log_pred
        log_r = np.empty(n + 1)
        log_r[0] = _logsumexp(joint) + self.log_h
        log_r[1:] = joint + self.log_1mh
        mu = np.empty(n + 1)
        mu[0], mu[1:] = self.prior.mu, self.mu + d / (kappa + 1.0)
        beta = np.empty(n + 1)
        beta[0], beta[1:] = self.prior.beta, self.beta * (1.0 + u)
        if n + 1 > self.max_run + 1:  # merge r = max_run + 1 into r = max_run
            log_r[-2] = np.logaddexp(log_r[-2], log_r[-1])
            log_r, mu, beta = log_r[:-1], mu[:-1], beta[:-1]
        self.log_r = log_r - _logsumexp(log_r)
        self.mu, self.beta = mu, beta
        return self.probs

    def short_run_mass(self, k: int) -> float:
        """P(1 <= r_t <= k): the current segment began within the last k data.

        r = 0 is left out: under a constant hazard its mass is the constant H.
        """
        return float(np.exp(self.log_r[1 : k + 1]).sum())

    def map_run(self) -> int:
        return int(np.argmax(self.log_r))
