"""Driving styles (paper section 3.3.1): K-means on (pc_a, pc_g), AOI proportions, ANOVA.

* :class:`DrivingStyleClustering` clusters drivers into two styles with
  :class:`sklearn.cluster.KMeans` on standardised features. The first feature is the
  percentage of affected cases pc_a; the cluster whose centre has the larger pc_a is the
  *affected* style C_a (label 0), the other the *unaffected* style C_u (label 1). The
  paper's features are ``[pc_a, pc_g]`` (pc_g: percentage of gaze time on the front area
  in following driving), both in percent; any further columns are clustered as well.
* :func:`aoi_proportions` turns a gaze log's AOI codes into the percentage of gaze time
  per area of interest (the paper's Fig. 4); samples are equally spaced in time, so the
  share of samples is the share of time.
* :func:`aoi_anova` is the paper's group comparison (Fig. 10): a one-way ANOVA
  (:func:`scipy.stats.f_oneway`) of each AOI proportion between the two styles.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike
from scipy import stats
from sklearn.base import BaseEstimator, ClusterMixin
from sklearn.cluster import KMeans
from sklearn.preprocessing import StandardScaler
from sklearn.utils.validation import check_is_fitted, validate_data

from hwp_env.errors import ConfigError, DataFormatError
from hwp_env.logs import GAZE_AOIS

__all__ = [
    "STYLE_NAMES",
    "DrivingStyleClustering",
    "aoi_anova",
    "aoi_proportions",
]

#: Style of each cluster label: 0 affected (C_a), 1 unaffected (C_u).
STYLE_NAMES: tuple[str, str] = ("affected", "unaffected")


class DrivingStyleClustering(ClusterMixin, BaseEstimator):
    """Two driving styles by K-means on standardised (pc_a, pc_g).

    Args:
        n_init: K-means restarts (``KMeans(n_init=...)``).
        random_state: Seed or generator passed to ``KMeans``; fix it for repeatable labels.
        standardize: Scale each feature to zero mean and unit variance before clustering
            (the features have different spreads; without it pc_g would dominate).

    Attributes:
        labels_: Style label per training driver: 0 affected, 1 unaffected.
        styles_: Style name per training driver (``STYLE_NAMES[label]``).
        cluster_centers_: Centre of each style in the original units, shape (2, n_features);
            row 0 is the affected centre (larger first feature).
        inertia_: K-means inertia in the standardised space.
        n_features_in_: Number of features seen in ``fit``.
    """

    def __init__(self, n_init: int = 10, random_state: int | np.random.RandomState | None = None,
                 standardize: bool = True) -> None:
        self.n_init = n_init
        self.random_state = random_state
        self.standardize = standardize

    def fit(self, X: ArrayLike, y: object = None) -> DrivingStyleClustering:
        """Clusters the drivers.

        Args:
            X: Features per driver, shape (n_drivers, n_features), first column pc_a [%].
            y: Ignored.

        Returns:
            self.

        Raises:
            ConfigError: Fewer than 2 drivers, or fewer than 2 distinct feature rows.
        """
        X = validate_data(self, X, dtype=np.float64)
        if X.shape[0] < 2:
            raise ConfigError(
                f"n_samples = {X.shape[0]}: clustering into two styles needs at least 2 drivers"
            )
        if np.unique(X, axis=0).shape[0] < 2:
            raise ConfigError(
                "all drivers have identical features; two styles cannot be separated"
            )
        self._scaler = StandardScaler(with_mean=self.standardize, with_std=self.standardize)
        Z = self._scaler.fit_transform(X)
        self._kmeans = KMeans(n_clusters=2, n_init=self.n_init, random_state=self.random_state)
        self._kmeans.fit(Z)
        centres = self._scaler.inverse_transform(self._kmeans.cluster_centers_)
        # Affected = larger pc_a centre; a tie goes to the larger remaining features.
        affected = max(range(2), key=lambda k: tuple(centres[k]))
        self._order = np.array([affected, 1 - affected])
        self._remap = np.argsort(self._order)
        self.cluster_centers_ = centres[self._order]
        self.labels_ = self._remap[self._kmeans.labels_]
        self.styles_ = np.asarray(STYLE_NAMES, dtype=object)[self.labels_]
        self.inertia_ = float(self._kmeans.inertia_)
        return self

    def predict(self, X: ArrayLike) -> np.ndarray:
        """Style label (0 affected, 1 unaffected) of the nearest centre, per driver.

        Raises:
            sklearn.exceptions.NotFittedError: Before :meth:`fit`.
        """
        check_is_fitted(self, "cluster_centers_")
        X = validate_data(self, X, dtype=np.float64, reset=False)
        return self._remap[self._kmeans.predict(self._scaler.transform(X))]

    def predict_style(self, X: ArrayLike) -> np.ndarray:
        """Style name (``"affected"`` / ``"unaffected"``) per driver."""
        return np.asarray(STYLE_NAMES, dtype=object)[self.predict(X)]


def aoi_proportions(aoi_codes: ArrayLike) -> dict[str, float]:
    """Percentage of gaze samples (= time, at a constant rate) per AOI.

    Args:
        aoi_codes: AOI code per gaze sample (indices into ``GAZE_AOIS``: 0 panel, 1 front,
            2 lane_markers, 3 other).

    Returns:
        AOI name -> percentage [%], every AOI of ``GAZE_AOIS``, summing to 100.

    Raises:
        DataFormatError: No samples, or a code that is not an AOI.
    """
    codes = np.asarray(aoi_codes)
    if codes.ndim != 1 or codes.size == 0:
        raise DataFormatError(f"gaze AOI codes must be a non-empty 1-D array, got shape {codes.shape}")
    if not np.issubdtype(codes.dtype, np.integer):
        raise DataFormatError(f"gaze AOI codes must be integers, got dtype {codes.dtype}")
    bad = (codes < 0) | (codes >= len(GAZE_AOIS))
    if bad.any():
        raise DataFormatError(
            f"gaze AOI code {int(codes[bad][0])} is not one of 0..{len(GAZE_AOIS) - 1} "
            f"({', '.join(GAZE_AOIS)})"
        )
    counts = np.bincount(codes, minlength=len(GAZE_AOIS))
    return {name: 100.0 * float(c) / codes.size for name, c in zip(GAZE_AOIS, counts)}


def aoi_anova(
    proportions: pd.DataFrame,
    styles: Sequence[str] | ArrayLike,
    aois: Sequence[str] = ("panel", "front", "lane_markers"),
) -> pd.DataFrame:
    """One-way ANOVA of each AOI proportion between the affected and unaffected drivers.

    Args:
        proportions: One row per driver, one column per AOI [%].
        styles: Style per row (``"affected"`` or ``"unaffected"``).
        aois: Columns to test (the paper's three areas by default).

    Returns:
        One row per AOI with ``mean_affected``, ``mean_unaffected`` [%], ``n_affected``,
        ``n_unaffected``, ``F`` and ``p``. ``F`` and ``p`` are NaN where the test is
        undefined (no variation within both groups, or a single driver in total per group).

    Raises:
        ConfigError: Lengths differ, a style is unknown, a group is empty or an AOI column
            is missing.
    """
    labels = np.asarray(styles, dtype=object)
    if labels.shape != (len(proportions),):
        raise ConfigError(
            f"styles has {labels.size} entries, proportions has {len(proportions)} rows"
        )
    unknown = sorted({str(s) for s in labels} - set(STYLE_NAMES))
    if unknown:
        raise ConfigError(f"unknown style {unknown[0]!r}; expected one of {STYLE_NAMES}")
    missing = [aoi for aoi in aois if aoi not in proportions.columns]
    if missing:
        raise ConfigError(
            f"proportions has no column {missing[0]!r}; columns: {list(proportions.columns)}"
        )
    affected = labels == "affected"
    if affected.all() or not affected.any():
        raise ConfigError(
            "aoi_anova needs drivers of both styles; got only "
            f"{'affected' if affected.any() else 'unaffected'} drivers"
        )
    rows = []
    for aoi in aois:
        values = proportions[aoi].to_numpy(dtype=float)
        a, u = values[affected], values[~affected]
        with warnings.catch_warnings():
            # Degenerate groups (constant values, too few drivers) give NaN, documented.
            warnings.simplefilter("ignore")
            result = stats.f_oneway(a, u)
        rows.append({
            "aoi": aoi,
            "mean_affected": float(a.mean()),
            "mean_unaffected": float(u.mean()),
            "n_affected": int(a.size),
            "n_unaffected": int(u.size),
            "F": float(result.statistic),
            "p": float(result.pvalue),
        })
    return pd.DataFrame(rows).set_index("aoi")
