"""The gap statistic: exact 2-means, two blobs against one, degenerate populations."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from hwp_env.errors import ConfigError
from personalization.cluster_validity import gap_statistic, two_means_wss


def brute_two_means(X):
    best = math.inf
    for mask in itertools.product([False, True], repeat=X.shape[0] - 1):
        m = np.r_[False, mask]
        if m.all() or not m.any():
            continue
        best = min(best, sum(np.sum((X[g] - X[g].mean(axis=0)) ** 2) for g in (m, ~m)))
    return best


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("dims", [1, 2])
def test_two_means_is_the_exact_optimum(seed, dims):
    X = np.random.default_rng(seed).normal(size=(11, dims))
    assert two_means_wss(X) == pytest.approx(brute_two_means(X), rel=1e-9)


def test_two_means_of_repeated_points():
    X = np.array([[0.0, 0.0]] * 3 + [[1.0, 2.0]] * 4)
    assert two_means_wss(X) == pytest.approx(0.0, abs=1e-12)
    assert two_means_wss(np.zeros((4, 2))) == 0.0


def test_more_than_two_features_use_kmeans():
    X = np.random.default_rng(0).normal(size=(9, 3))
    assert two_means_wss(X, random_state=0) == pytest.approx(brute_two_means(X), rel=1e-6)


def test_two_well_separated_blobs_give_two_clusters():
    rng = np.random.default_rng(0)
    X = np.r_[rng.normal([70, 53], [10, 3], (8, 2)), rng.normal([20, 43], [8, 3], (8, 2))]
    result = gap_statistic(X, random_state=0)
    assert result.n_clusters == 2 and result.separable
    assert result.gap[1] - result.s2 > result.gap[0]
    assert result.n_references == 500


@pytest.mark.parametrize("seed", range(5))
def test_one_uniform_blob_gives_one_cluster(seed):
    X = np.random.default_rng(seed).uniform([0, 35], [40, 50], size=(16, 2))
    result = gap_statistic(X, random_state=seed)
    assert result.n_clusters == 1 and not result.separable


def test_one_elongated_gaussian_blob_gives_one_cluster():
    """The principal-axes reference keeps a correlated blob from looking like two."""
    rng = np.random.default_rng(11)
    X = rng.normal(size=(20, 2)) @ np.array([[3.0, 2.0], [0.0, 0.4]])
    assert gap_statistic(X, random_state=1).n_clusters == 1


def test_gap_statistic_is_seeded():
    X = np.random.default_rng(4).normal(size=(16, 2))
    assert gap_statistic(X, random_state=3) == gap_statistic(X, random_state=3)


def test_degenerate_populations():
    same = gap_statistic(np.ones((5, 2)))
    assert same.n_clusters == 1 and math.isnan(same.gap[0])
    split = gap_statistic(np.array([[0.0, 0.0]] * 4 + [[5.0, 1.0]] * 4), random_state=0)
    assert split.gap[1] == math.inf and split.separable
    with pytest.raises(ConfigError, match=r"shape \(n >= 3, d\), got \(2, 2\)"):
        gap_statistic(np.zeros((2, 2)))
    with pytest.raises(ConfigError, match=r"n_references = 5 is out of range \[10, inf\)"):
        gap_statistic(np.zeros((4, 2)), n_references=5)


def test_many_points_take_k_means_and_find_the_separated_split():
    """Above EXACT_MAX_POINTS the O(n^3) enumeration gives way to K-means (10 starts): on
    two far-apart blobs the optimum is the blobs, whose WSS is known in closed form."""
    from personalization.cluster_validity import EXACT_MAX_POINTS

    rng = np.random.default_rng(3)
    for n in (EXACT_MAX_POINTS, EXACT_MAX_POINTS + 1, 1000):
        a, b = rng.normal(0.0, 1.0, (n // 2, 2)), rng.normal(40.0, 1.0, (n - n // 2, 2))
        blobs = float(np.sum((a - a.mean(axis=0)) ** 2) + np.sum((b - b.mean(axis=0)) ** 2))
        assert two_means_wss(np.vstack([a, b]), random_state=0) == pytest.approx(blobs, rel=1e-9)
