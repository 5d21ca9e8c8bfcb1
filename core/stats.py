"""Statistics every table shares: seeded stratified bootstrap CIs, reliability, separability.

Spread across seeds uses the population standard deviation (ddof = 0, `SEED_DDOF`): the paper
does not say which; docs/metrics.md records the choice.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Literal

import numpy as np

SEED_DDOF = 0
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0


@dataclass(frozen=True)
class Interval:
    low: float
    high: float


def stratified_bootstrap(
    values: Sequence[float],
    strata: Sequence[object],
    statistic: Literal["mean", "mean_of_means"] | Callable[[np.ndarray, np.ndarray], float]
    = "mean",
    confidence: float = 0.95,
    n_resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> Interval:
    """Percentile CI of a statistic, resampling episodes with replacement within each stratum.

    Strata are seeds (rliable-style: each seed keeps its episode count, so a resample never
    turns a five-seed result into a four-seed one). "mean" is the pooled mean, "mean_of_means"
    the mean over strata of each stratum's mean (both vectorised); a callable gets
    (values, strata) of each resample. Reproducible: the generator is seeded and strata are
    visited in sorted order.
    """
    x = np.asarray(values, dtype=float)
    s = np.asarray(strata)
    if x.size == 0:
        return Interval(float("nan"), float("nan"))
    groups = [np.flatnonzero(s == key) for key in sorted(set(s.tolist()))]
    gen = np.random.default_rng(seed)
    draws = [g[gen.integers(0, len(g), (n_resamples, len(g)))] for g in groups]
    if statistic == "mean":
        out = np.concatenate([x[d] for d in draws], axis=1).mean(axis=1)
    elif statistic == "mean_of_means":
        out = np.stack([x[d].mean(axis=1) for d in draws], axis=1).mean(axis=1)
    else:
        out = np.empty(n_resamples)
        for b in range(n_resamples):
            idx = np.concatenate([d[b] for d in draws])
            out[b] = statistic(x[idx], s[idx])
    alpha = (1 - confidence) / 2
    low, high = np.nanquantile(out, [alpha, 1 - alpha])
    return Interval(float(low), float(high))


def seed_means(values: Sequence[float], strata: Sequence[object]) -> dict[object, float]:
    """The mean of `values` per stratum (seed), in sorted stratum order."""
    x = np.asarray(values, dtype=float)
    s = np.asarray(strata)
    return {key: float(np.mean(x[s == key])) for key in sorted(set(s.tolist()))}


def reliability(rates: Sequence[float]) -> float:
    """R = min_c D_c / max_c D_c (paper eq. "reliability"); NaN when every D_c is 0 or there
    is only one condition (R = 1 would read as a measured agreement)."""
    r = np.asarray(rates, dtype=float)
    if r.size < 2 or np.max(r) == 0:
        return float("nan")
    return float(np.min(r) / np.max(r))


def spread(rates: Sequence[float]) -> float:
    """Standard deviation across seeds; exactly 0 when every seed agrees, NaN (undefined,
    shown as a dash) for fewer than two seeds."""
    r = np.asarray(rates, dtype=float)
    if r.size < 2:
        return float("nan")
    if np.all(r == r[0]):
        return 0.0
    return float(np.std(r, ddof=SEED_DDOF))


def coefficient_of_variation(rates: Sequence[float]) -> float:
    """sigma / mu across seeds; 0 for identical non-zero seeds, NaN when the mean is 0 or
    there is one seed."""
    r = np.asarray(rates, dtype=float)
    mean = float(np.mean(r)) if r.size else 0.0
    return spread(r) / mean if mean else float("nan")


def detection_floor(rates: Sequence[float]) -> float:
    """mu - sigma across seeds (the paper's Overcooked "floor")."""
    r = np.asarray(rates, dtype=float)
    return float(np.mean(r)) - spread(r)


# ----------------------------------------------------------------------------- separability

SEPARABILITY_DIM = 8  # every method's embeddings are projected to this many PCA components
MIN_POINTS_PER_TYPE = 50  # a type with fewer embedded steps is left out (and named)
# Directions whose singular value is below this share of the largest are dropped: stored
# embeddings are float16 deviations (2^-11 ~ 5e-4 relative rounding, core/traces.py), so a
# direction that small is rounding noise (e.g. a type posterior's sum-to-one constraint), and
# sphering would blow it up to unit variance.
RANK_TOLERANCE = 2e-3


def gaussian_fit(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and Ledoit-Wolf shrinkage covariance (well conditioned for any n and width)."""
    from sklearn.covariance import LedoitWolf

    fit = LedoitWolf().fit(np.asarray(x, dtype=float))
    return fit.location_, fit.covariance_


def bhattacharyya(
    mean1: np.ndarray, cov1: np.ndarray, mean2: np.ndarray, cov2: np.ndarray
) -> float:
    """Bhattacharyya distance between two Gaussians.

    D_B = 1/8 (mu1-mu2)^T S^-1 (mu1-mu2) + 1/2 ln(det S / sqrt(det S1 det S2)), S = (S1+S2)/2.
    """
    cov = (cov1 + cov2) / 2
    diff = np.asarray(mean1) - np.asarray(mean2)
    term1 = float(diff @ np.linalg.solve(cov, diff)) / 8
    _, logdet = np.linalg.slogdet(cov)
    _, logdet1 = np.linalg.slogdet(cov1)
    _, logdet2 = np.linalg.slogdet(cov2)
    return term1 + 0.5 * (logdet - 0.5 * (logdet1 + logdet2))


def project(x: np.ndarray, labels: np.ndarray, dim: int = SEPARABILITY_DIM) -> np.ndarray:
    """The pooled embeddings' first `dim` principal components, sphered by their pooled
    within-type covariance: every method is compared in the same number of dimensions, and
    the Ledoit-Wolf target (a multiple of the identity) is then the types' common shape, so
    shrinkage biases no method's distances by its embedding's scale. Directions without
    variance at the stored precision (`RANK_TOLERANCE`; e.g. a type posterior's sum-to-one
    constraint) are dropped first, so an embedding of lower rank keeps its rank."""
    x = np.asarray(x, dtype=float)
    centred = x - x.mean(axis=0)
    _, sv, vt = np.linalg.svd(centred, full_matrices=False)
    k = min(dim, int(np.sum(sv > sv[0] * RANK_TOLERANCE))) if sv.size and sv[0] > 0 else 0
    if k == 0:
        raise ValueError("separability needs embeddings that vary")
    pcs = centred @ vt[:k].T
    within = sum(np.cov(pcs[labels == c], rowvar=False, bias=True).reshape(k, k)
                 * np.sum(labels == c) for c in set(labels.tolist())) / len(pcs)
    values, vectors = np.linalg.eigh(within)
    values = np.maximum(values, values.max() * 1e-9)
    return pcs @ vectors / np.sqrt(values)


@dataclass(frozen=True)
class Separability:
    min_distance: float
    mean_distance: float
    hardest_pair: tuple[str, str]
    silhouette: float
    pairs: dict[tuple[str, str], float]
    dim: int  # the projection's dimension (SEPARABILITY_DIM unless the embedding has lower rank)
    left_out: tuple[str, ...]  # types with fewer than `min_points` points


def separability(
    embeddings: np.ndarray,
    labels: Sequence[str],
    dim: int = SEPARABILITY_DIM,
    min_points: int = MIN_POINTS_PER_TYPE,
    max_silhouette_points: int = 2000,
    seed: int = BOOTSTRAP_SEED,
) -> Separability:
    """Pairwise Bhattacharyya distances of per-type Gaussian fits, and the silhouette score,
    comparable across methods whatever their embedding width: both are computed on the
    pooled embeddings' first `dim` principal components, sphered by the within-type
    covariance (`project`), with Ledoit-Wolf covariances, over the types with at least
    `min_points` points.

    The hardest pair is the pair of types at minimum distance. Silhouette (scikit-learn,
    Euclidean, in the projection) runs on a seeded subsample of at most
    `max_silhouette_points` points. Raises ValueError when fewer than two types have enough
    points.
    """
    from sklearn.metrics import silhouette_score

    x = np.asarray(embeddings, dtype=float)
    y = np.asarray(labels)
    counts = {k: int(np.sum(y == k)) for k in sorted(set(y.tolist()))}
    types = [k for k, n in counts.items() if n >= min_points]
    if len(types) < 2:
        raise ValueError(f"separability needs at least two types with {min_points} or more "
                         f"points; got {counts}")
    keep = np.isin(y, types)
    x, y = project(x[keep], y[keep], dim), y[keep]
    fits = {k: gaussian_fit(x[y == k]) for k in types}
    pairs = {(a, b): bhattacharyya(*fits[a], *fits[b]) for a, b in combinations(types, 2)}
    hardest = min(pairs, key=pairs.get)
    if len(x) > max_silhouette_points:
        sub = np.random.default_rng(seed).choice(len(x), max_silhouette_points, replace=False)
        x, y = x[sub], y[sub]
    sil = float(silhouette_score(x, y)) if len(set(y.tolist())) > 1 else float("nan")
    return Separability(
        min_distance=pairs[hardest],
        mean_distance=float(np.mean(list(pairs.values()))),
        hardest_pair=hardest,
        silhouette=sil,
        pairs=pairs,
        dim=x.shape[1],
        left_out=tuple(k for k in counts if k not in types),
    )
