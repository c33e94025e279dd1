"""Are two driving styles warranted? The gap statistic for one against two clusters.

K-means always returns the clusters it is asked for, also for a population in which
nobody responds. :func:`gap_statistic` (Tibshirani, Walther & Hastie 2001, *Estimating
the number of clusters in a data set via the gap statistic*, JRSS B 63) compares the
within-cluster sum of squares ``W_k`` of the standardised features for k = 1 and 2 with
its expectation under a null of no clusters: uniform reference sets in the box of the
data's principal axes (the paper's reference "b"). ``Gap(k) = E*[log W_k] - log W_k``;
two clusters are chosen when ``Gap(1) < Gap(2) - s_2``, ``s_2 = sd*(log W_2) sqrt(1 + 1/B)``
(the paper's rule at k = 1). ``W_2`` is the exact optimum of the 2-means problem for up to
two features (:func:`two_means_wss`), so the decision does not depend on K-means restarts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from sklearn.cluster import KMeans

from hwp_env.checks import check_scalar
from hwp_env.errors import ConfigError

__all__ = ["DEFAULT_N_REFERENCES", "EXACT_MAX_POINTS", "GapStatistic", "gap_statistic", "two_means_wss"]

#: Uniform reference sets of the gap statistic (B).
DEFAULT_N_REFERENCES = 500


@dataclass(frozen=True)
class GapStatistic:
    """The gap statistic for k = 1 and k = 2 (index 0 and 1 of each pair).

    Attributes:
        log_wss: ``log W_k`` of the (standardised) data.
        reference_log_wss: Mean of ``log W_k`` over the reference sets (the null).
        reference_sd: Standard deviation of ``log W_k`` over the reference sets.
        gap: ``Gap(k)`` = reference mean - ``log W_k``.
        n_references: Reference sets drawn (B).
        n_clusters: The chosen number of clusters, 1 or 2.
    """

    log_wss: tuple[float, float]
    reference_log_wss: tuple[float, float]
    reference_sd: tuple[float, float]
    gap: tuple[float, float]
    n_references: int
    n_clusters: int

    @property
    def s2(self) -> float:
        """``s_2 = sd_2 sqrt(1 + 1/B)``, the tolerance of the decision."""
        return self.reference_sd[1] * math.sqrt(1.0 + 1.0 / self.n_references)

    @property
    def separable(self) -> bool:
        """Whether two clusters are warranted (``Gap(1) < Gap(2) - s_2``)."""
        return self.n_clusters == 2

    def to_dict(self) -> dict[str, object]:
        """JSON-ready summary (infinite or undefined values as strings / None by the caller)."""
        return {
            "statistic": "gap (Tibshirani, Walther & Hastie 2001), k = 1 vs 2",
            "log_wss": list(self.log_wss),
            "reference_log_wss": list(self.reference_log_wss),
            "reference_sd": list(self.reference_sd),
            "gap": list(self.gap),
            "s2": self.s2,
            "n_references": self.n_references,
            "n_clusters": self.n_clusters,
            "separable": self.separable,
        }


#: Up to this many points the two-cluster optimum in the plane is found exactly.
EXACT_MAX_POINTS = 128


def _wss1(X: np.ndarray) -> float:
    return float(np.sum((X - X.mean(axis=0)) ** 2))


def _two_means_wss_planar(Z: np.ndarray) -> float:
    """Exact 2-means optimum of points in the plane, shape (n, 2), n >= 2.

    The optimal 2-partition is separated by a line (the bisector of its centres), so it
    is a prefix of the points sorted along some direction; the sorted order changes only
    at directions perpendicular to a difference of two points, so one direction inside
    each arc between those critical angles enumerates every such partition.
    """
    n = Z.shape[0]
    i, j = np.triu_indices(n, 1)
    diff = Z[j] - Z[i]
    diff = diff[np.any(diff != 0.0, axis=1)]
    critical = np.unique(np.mod(np.arctan2(diff[:, 1], diff[:, 0]) + 0.5 * np.pi, np.pi))
    if critical.size == 0:
        return 0.0  # all points coincide
    angles = 0.5 * (critical + np.r_[critical[1:], critical[0] + np.pi])
    directions = np.column_stack((np.cos(angles), np.sin(angles)))
    order = np.argsort(Z @ directions.T, axis=0)  # (n, directions)
    points = Z[order]  # (n, directions, 2)
    sums = np.cumsum(points, axis=0)
    squares = np.cumsum(np.sum(points ** 2, axis=2), axis=0)
    k = np.arange(1, n)[:, None]
    left = squares[:-1] - np.sum(sums[:-1] ** 2, axis=2) / k
    rest = sums[-1] - sums[:-1]
    right = (squares[-1] - squares[:-1]) - np.sum(rest ** 2, axis=2) / (n - k)
    return float(max(np.min(left + right), 0.0))


def two_means_wss(X: ArrayLike, random_state: int | np.random.Generator | None = None) -> float:
    """Smallest within-cluster sum of squares of a split into two clusters.

    Exact for one or two features and at most :data:`EXACT_MAX_POINTS` points (every
    linearly separable split is tried: O(n^3) time and memory, 24 GB at 1,000 points);
    otherwise the best of 10 K-means runs (``random_state`` seeds them).

    Args:
        X: Points, shape (n, d) with n >= 2.
        random_state: Seed of the K-means fallback (d > 2 only).

    Returns:
        ``W_2`` in the squared units of ``X``.
    """
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[0] < 2:
        raise ConfigError(f"two_means_wss needs points of shape (n >= 2, d), got {X.shape}")
    if X.shape[1] <= 2 and X.shape[0] <= EXACT_MAX_POINTS:
        planar = X if X.shape[1] == 2 else np.column_stack((X, np.zeros(X.shape[0])))
        return _two_means_wss_planar(planar - planar.mean(axis=0))
    seed = np.random.default_rng(random_state).integers(2**31 - 1)
    return float(KMeans(n_clusters=2, n_init=10, random_state=int(seed)).fit(X).inertia_)


def _log(value: float) -> float:
    return math.log(value) if value > 0.0 else -math.inf


def gap_statistic(
    X: ArrayLike,
    *,
    n_references: int = DEFAULT_N_REFERENCES,
    standardize: bool = True,
    random_state: int | np.random.Generator | None = None,
) -> GapStatistic:
    """The gap statistic of k = 1 against k = 2 clusters, with its decision.

    Args:
        X: Features per driver, shape (n, d), n >= 3 (e.g. pc_a, pc_g in percent).
        n_references: Reference sets B, >= 10.
        standardize: Scale each feature to zero mean and unit variance first (as the
            style clustering does; a constant feature stays 0).
        random_state: Seed or generator of the reference sets.

    Returns:
        The statistic. Identical rows (``W_1 = 0``) give one cluster with NaN gaps; a
        perfect split (``W_2 = 0 < W_1``) gives ``Gap(2) = inf`` and two clusters.

    Raises:
        ConfigError: Fewer than 3 rows, non-finite features, or B < 10.
    """
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[0] < 3 or not np.all(np.isfinite(X)):
        raise ConfigError(
            f"the gap statistic needs finite features of shape (n >= 3, d), got {X.shape}"
        )
    check_scalar(n_references, "n_references", min_val=10, integer=True)
    rng = np.random.default_rng(random_state)
    Z = X - X.mean(axis=0)
    if standardize:
        scale = Z.std(axis=0)
        Z = Z / np.where(scale > 0.0, scale, 1.0)
    log_w = (_log(_wss1(Z)), _log(two_means_wss(Z, rng)))
    if log_w[0] == -math.inf:
        nan2 = (math.nan, math.nan)
        return GapStatistic(log_w, nan2, nan2, nan2, int(n_references), 1)
    # Reference "b": uniform in the bounding box of the principal components.
    _, _, vt = np.linalg.svd(Z, full_matrices=False)
    rotated = Z @ vt.T
    low, high = rotated.min(axis=0), rotated.max(axis=0)
    reference = np.empty((int(n_references), 2))
    for b in range(int(n_references)):
        R = rng.uniform(low, high, size=rotated.shape) @ vt
        reference[b] = (_log(_wss1(R)), _log(two_means_wss(R, rng)))
    mean, sd = reference.mean(axis=0), reference.std(axis=0)
    gap = (float(mean[0] - log_w[0]), float(mean[1] - log_w[1]))
    s2 = float(sd[1]) * math.sqrt(1.0 + 1.0 / n_references)
    n_clusters = 2 if gap[0] < gap[1] - s2 else 1
    return GapStatistic(
        log_wss=(float(log_w[0]), float(log_w[1])),
        reference_log_wss=(float(mean[0]), float(mean[1])),
        reference_sd=(float(sd[0]), float(sd[1])),
        gap=gap,
        n_references=int(n_references),
        n_clusters=n_clusters,
    )
