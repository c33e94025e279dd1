"""Driving-style clustering, AOI proportions and the AOI ANOVA."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from sklearn.exceptions import NotFittedError
from sklearn.utils.estimator_checks import parametrize_with_checks

from hwp_env.errors import ConfigError, DataFormatError
from personalization.styles import (
    STYLE_NAMES,
    DrivingStyleClustering,
    aoi_anova,
    aoi_proportions,
)


@parametrize_with_checks([DrivingStyleClustering(random_state=0)])
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


def two_groups(rng, n=8):
    """Affected drivers: high pc_a and pc_g; unaffected: low (percent)."""
    affected = np.c_[rng.normal(45, 8, n), rng.normal(53, 3, n)]
    unaffected = np.c_[rng.normal(12, 5, n), rng.normal(43, 3, n)]
    return np.vstack([affected, unaffected]), np.r_[np.zeros(n, int), np.ones(n, int)]


def test_clusters_are_the_two_styles_with_affected_first():
    X, truth = two_groups(np.random.default_rng(0))
    model = DrivingStyleClustering(random_state=0)
    assert model.fit(X) is model
    np.testing.assert_array_equal(model.labels_, truth)
    assert list(model.styles_[:8]) == ["affected"] * 8
    assert list(model.styles_[8:]) == ["unaffected"] * 8
    # Centres in the original units: the group means.
    np.testing.assert_allclose(model.cluster_centers_[0], X[:8].mean(axis=0))
    np.testing.assert_allclose(model.cluster_centers_[1], X[8:].mean(axis=0))
    assert model.cluster_centers_[0, 0] > model.cluster_centers_[1, 0]
    np.testing.assert_array_equal(model.predict(X), truth)
    assert list(model.predict_style([[60.0, 55.0], [5.0, 40.0]])) == list(STYLE_NAMES)


def test_labels_follow_pc_a_whatever_the_kmeans_numbering():
    X, truth = two_groups(np.random.default_rng(1))
    for seed in range(5):
        np.testing.assert_array_equal(DrivingStyleClustering(random_state=seed).fit(X).labels_, truth)
    # Reversed row order: the affected cluster is still label 0.
    np.testing.assert_array_equal(
        DrivingStyleClustering(random_state=0).fit(X[::-1]).labels_, truth[::-1]
    )


def test_deterministic_under_a_seed():
    X = np.random.default_rng(2).uniform(0, 100, size=(16, 2))
    a = DrivingStyleClustering(random_state=3).fit(X)
    b = DrivingStyleClustering(random_state=3).fit(X)
    np.testing.assert_array_equal(a.labels_, b.labels_)
    np.testing.assert_array_equal(a.cluster_centers_, b.cluster_centers_)


def test_standardisation_keeps_the_wide_feature_from_dominating():
    # pc_a separates the groups; pc_g is spread evenly over a wider range, not clustered.
    rng = np.random.default_rng(4)
    pc_a = np.r_[rng.normal(50, 2, 8), rng.normal(10, 2, 8)]
    pc_g = rng.permutation(np.linspace(0.0, 100.0, 16))
    X = np.c_[pc_a, pc_g]
    truth = np.r_[np.zeros(8, int), np.ones(8, int)]
    np.testing.assert_array_equal(DrivingStyleClustering(random_state=0).fit(X).labels_, truth)
    raw = DrivingStyleClustering(random_state=0, standardize=False).fit(X)
    assert not np.array_equal(raw.labels_, truth)  # unscaled K-means splits on pc_g


def test_predict_before_fit_raises():
    with pytest.raises(NotFittedError, match="DrivingStyleClustering instance is not fitted"):
        DrivingStyleClustering().predict([[1.0, 2.0]])


def test_fit_rejects_degenerate_populations():
    with pytest.raises(ConfigError, match="n_samples = 1: clustering into two styles needs at least 2"):
        DrivingStyleClustering().fit([[10.0, 40.0]])
    with pytest.raises(ConfigError, match="all drivers have identical features"):
        DrivingStyleClustering().fit([[10.0, 40.0]] * 4)


def test_aoi_proportions_are_percent_of_samples():
    codes = np.array([0, 1, 1, 1, 2, 2, 3, 1], dtype=np.int16)
    proportions = aoi_proportions(codes)
    assert proportions == {"panel": 12.5, "front": 50.0, "lane_markers": 25.0, "other": 12.5}
    assert aoi_proportions(np.ones(5, int))["panel"] == 0.0


@pytest.mark.parametrize(
    ("codes", "match"),
    [
        (np.array([], dtype=int), "must be a non-empty 1-D array"),
        (np.array([0, 4]), r"gaze AOI code 4 is not one of 0..3 \(panel, front, lane_markers, other\)"),
        (np.array([0.5]), "must be integers, got dtype float64"),
    ],
)
def test_aoi_proportions_reject_bad_codes(codes, match):
    with pytest.raises(DataFormatError, match=match):
        aoi_proportions(codes)


def test_aoi_anova_matches_scipy():
    rng = np.random.default_rng(5)
    proportions = pd.DataFrame({
        "panel": rng.normal(15, 4, 16),
        "front": np.r_[rng.normal(53, 3, 8), rng.normal(43, 3, 8)],
        "lane_markers": rng.normal(20, 4, 16),
    })
    styles = ["affected"] * 8 + ["unaffected"] * 8
    table = aoi_anova(proportions, styles)
    assert list(table.index) == ["panel", "front", "lane_markers"]
    expected = stats.f_oneway(proportions["front"][:8], proportions["front"][8:])
    assert table.loc["front", "F"] == pytest.approx(expected.statistic)
    assert table.loc["front", "p"] == pytest.approx(expected.pvalue)
    assert table.loc["front", "p"] < 0.01
    assert table.loc["front", "mean_affected"] == pytest.approx(proportions["front"][:8].mean())
    assert table.loc["front", "n_unaffected"] == 8


def test_aoi_anova_of_constant_groups_is_nan_without_warnings(recwarn):
    proportions = pd.DataFrame({"panel": [10.0] * 4, "front": [50.0] * 4, "lane_markers": [5.0] * 4})
    table = aoi_anova(proportions, ["affected", "affected", "unaffected", "unaffected"])
    assert table["F"].isna().all()
    assert len(recwarn) == 0


@pytest.mark.parametrize(
    ("styles", "columns", "match"),
    [
        (["affected"] * 3, ["panel", "front", "lane_markers"], "needs drivers of both styles; got only affected"),
        (["affected", "other", "unaffected"], ["panel", "front", "lane_markers"], "unknown style 'other'"),
        (["affected", "unaffected"], ["panel", "front", "lane_markers"], "styles has 2 entries, proportions has 3 rows"),
        (["affected", "unaffected", "affected"], ["panel", "front"], "proportions has no column 'lane_markers'"),
    ],
)
def test_aoi_anova_rejects_bad_input(styles, columns, match):
    proportions = pd.DataFrame(np.ones((3, len(columns))), columns=columns)
    with pytest.raises(ConfigError, match=match):
        aoi_anova(proportions, styles)
