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
from scipy.special import gammaln, logsumexp


@dataclass(frozen=True)
class NormalGamma:
    """Prior over a segment's mean and precision (paper: Student-t observation model)."""

    mu: float = 0.0
    kappa: float = 1.0
    alpha: float = 1.0
    beta: float = 1.0


def student_t_logpdf(x: float, mu, kappa, alpha, beta) -> np.ndarray:
    """Log posterior-predictive of a Normal-Gamma: t_{2 alpha}(mu, beta (kappa+1)/(alpha kappa))."""
    nu = 2.0 * alpha
    scale2 = beta * (kappa + 1.0) / (alpha * kappa)
    z2 = (x - mu) ** 2 / scale2
    return (
        gammaln((nu + 1.0) / 2.0)
        - gammaln(nu / 2.0)
        - 0.5 * np.log(np.pi * nu * scale2)
        - (nu + 1.0) / 2.0 * np.log1p(z2 / nu)
    )


class RunLengthPosterior:
    """Streaming run-length posterior; `update(x)` returns p(r_t | x_1..x_t) as probabilities."""

    def __init__(self, hazard: float, prior: NormalGamma, max_run: int) -> None:
        if not 0.0 < hazard < 1.0:
            raise ValueError("hazard must lie in (0, 1)")
        self.log_h = np.log(hazard)
        self.log_1mh = np.log1p(-hazard)
        self.prior = prior
        self.max_run = max_run
        self.reset()

    def reset(self) -> None:
        p = self.prior
        self.log_r = np.zeros(1)  # r = 0 with certainty before any datum
        self.mu = np.array([p.mu])
        self.kappa = np.array([p.kappa])
        self.alpha = np.array([p.alpha])
        self.beta = np.array([p.beta])

    @property
    def probs(self) -> np.ndarray:
        return np.exp(self.log_r)

    def update(self, x: float) -> np.ndarray:
        x = float(x)
        log_pred = student_t_logpdf(x, self.mu, self.kappa, self.alpha, self.beta)
        joint = self.log_r + log_pred
        log_r = np.concatenate(([logsumexp(joint) + self.log_h], joint + self.log_1mh))
        p = self.prior
        mu = np.concatenate(([p.mu], (self.kappa * self.mu + x) / (self.kappa + 1.0)))
        beta = np.concatenate(
            ([p.beta], self.beta + self.kappa * (x - self.mu) ** 2 / (2.0 * (self.kappa + 1.0)))
        )
        kappa = np.concatenate(([p.kappa], self.kappa + 1.0))
        alpha = np.concatenate(([p.alpha], self.alpha + 0.5))
        if len(log_r) > self.max_run + 1:  # merge r = max_run + 1 into r = max_run
            log_r[-2] = np.logaddexp(log_r[-2], log_r[-1])
            log_r, mu, kappa, alpha, beta = (a[:-1] for a in (log_r, mu, kappa, alpha, beta))
        self.log_r = log_r - logsumexp(log_r)
        self.mu, self.kappa, self.alpha, self.beta = mu, kappa, alpha, beta
        return self.probs

    def short_run_mass(self, k: int) -> float:
        """P(1 <= r_t <= k): the current segment began within the last k data.

        r = 0 is left out: under a constant hazard its mass is the constant H.
        """
        return float(np.exp(logsumexp(self.log_r[1 : k + 1]))) if len(self.log_r) > 1 else 0.0

    def map_run(self) -> int:
        return int(np.argmax(self.log_r))
