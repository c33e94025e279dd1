"""The personal time headway T_p: the one rule shared by every hwp pipeline.

The paper (section 3.3.2) takes T_p at each speed as "the average time headway of the
corresponding experiment stage". Simulated driving logs (:mod:`personalization.pipeline`)
and recorded car-following pairs (``hwp calibrate-idm``) get it the same way: select
steady car following (:func:`steady_following_mask`, thresholds in
:class:`SteadyFollowingRule`), assign the samples to speed bands
(:func:`assign_speed_bands`) and average net gap / follower speed per band
(:func:`time_headway_per_band`); :func:`personal_time_headway` does all three. A band
with too few samples is left out rather than guessed; :func:`fill_missing_bands`
completes a map for a consumer that needs every band. The rule and its thresholds are
spelled out in ``docs/car-following-calibration.md`` ("The T_p rule"). Pure numpy on
per-sample arrays.
"""


from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from hwp_env.checks import check_scalar, show_value
from hwp_env.errors import ConfigError, DataFormatError
from hwp_env.units import MPS_TO_KMH, PAPER_SPEED_BANDS_KMH

__all__ = [
    "BandHeadways",
    "SteadyFollowingRule",
    "assign_speed_bands",
    "fill_missing_bands",
    "personal_time_headway",
    "steady_following_mask",
    "time_headway_per_band",
]


@dataclass(frozen=True)
class SteadyFollowingRule:
    """Which samples count as steady car following (``docs/car-following-calibration.md``).

    Attributes:
        settle_time_s: Samples this long after the start of a following stretch are
            dropped [s].
        exclusion_margin_s: Samples this close to a caller-excluded sample are dropped [s].
        min_follower_speed_mps: Minimum follower speed [m/s].
        max_relative_speed_mps: Maximum |leader speed - follower speed| [m/s].
        max_abs_accel_mps2: Maximum |follower acceleration| [m/s^2].
        max_time_headway_s: Maximum net gap / follower speed [s].
        min_samples: Fewest selected samples for a band to get a headway.
    """

    settle_time_s: float = 3.0
    exclusion_margin_s: float = 2.0
    min_follower_speed_mps: float = 5.0
    max_relative_speed_mps: float = 1.0
    max_abs_accel_mps2: float = 0.5
    max_time_headway_s: float = 6.0
    min_samples: int = 10

    def __post_init__(self) -> None:
        for name, unit in (
            ("settle_time_s", "s"),
            ("exclusion_margin_s", "s"),
            ("min_follower_speed_mps", "m/s"),
            ("max_relative_speed_mps", "m/s"),
            ("max_abs_accel_mps2", "m/s^2"),
        ):
            check_scalar(getattr(self, name), f"SteadyFollowingRule.{name}", min_val=0.0, unit=unit)
        check_scalar(self.max_time_headway_s, "SteadyFollowingRule.max_time_headway_s", min_val=0.0,
                     include_boundaries="neither", unit="s")
        check_scalar(self.min_samples, "SteadyFollowingRule.min_samples", min_val=1, integer=True)


@dataclass(frozen=True)
class BandHeadways:
    """Mean time headway per speed band.

    Attributes:
        time_headway_s: Band centre [km/h] -> mean time headway [s]; only measured bands.
        n_samples: Band centre [km/h] -> number of selected samples in the band
            (every band, also those below ``min_samples``).
    """

    time_headway_s: dict[int, float] = field(default_factory=dict)
    n_samples: dict[int, int] = field(default_factory=dict)


def _as_1d(name: str, values: object, n: int | None = None) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise DataFormatError(f"{name} must be one-dimensional, got shape {array.shape}")
    if n is not None and len(array) != n:
        raise DataFormatError(f"{name} has {len(array)} samples, expected {n}")
    return array


def _dilate(mask: np.ndarray, time_s: np.ndarray, margin_s: float) -> np.ndarray:
    """Samples within ``margin_s`` of any True sample of ``mask``."""
    if margin_s <= 0.0 or not mask.any():
        return mask.copy()
    marked = time_s[mask]
    # Distance to the nearest marked time, through searchsorted on the sorted marks.
    idx = np.searchsorted(marked, time_s)
    before = np.abs(time_s - marked[np.clip(idx - 1, 0, len(marked) - 1)])
    after = np.abs(marked[np.clip(idx, 0, len(marked) - 1)] - time_s)
    return np.minimum(before, after) <= margin_s + 1e-9


def steady_following_mask(
    time_s: Sequence[float] | np.ndarray,
    gap_m: Sequence[float] | np.ndarray,
    follower_speed_mps: Sequence[float] | np.ndarray,
    leader_speed_mps: Sequence[float] | np.ndarray,
    *,
    follower_accel_mps2: Sequence[float] | np.ndarray | None = None,
    leader_present: Sequence[bool] | np.ndarray | None = None,
    same_lane: Sequence[bool] | np.ndarray | None = None,
    exclude: Sequence[bool] | np.ndarray | None = None,
    rule: SteadyFollowingRule = SteadyFollowingRule(),
) -> np.ndarray:
    """Boolean mask of the samples that count as steady car following.

    Args:
        time_s: Sample times [s], increasing.
        gap_m: Net gap to the leader [m] (any value where no leader is present).
        follower_speed_mps: Follower speed [m/s].
        leader_speed_mps: Leader speed [m/s] (any value where no leader is present).
        follower_accel_mps2: Follower acceleration [m/s^2]; when omitted it is the time
            derivative of the follower speed.
        leader_present: True where a leader exists; default: where ``gap_m`` is finite.
        same_lane: True where leader and follower share a lane; default: everywhere.
        exclude: True at samples to drop together with ``rule.exclusion_margin_s`` around
            them (merges, exits, lane changes); default: none.
        rule: Thresholds.

    Returns:
        Boolean array, one entry per sample.
    """
    t = _as_1d("time_s", time_s)
    n = len(t)
    if n > 1 and (np.diff(t) <= 0).any():
        raise DataFormatError("time_s must be strictly increasing")
    gap = _as_1d("gap_m", gap_m, n)
    v = _as_1d("follower_speed_mps", follower_speed_mps, n)
    v_lead = _as_1d("leader_speed_mps", leader_speed_mps, n)
    if follower_accel_mps2 is None:
        accel = np.gradient(v, t) if n > 1 else np.zeros(n)
    else:
        accel = _as_1d("follower_accel_mps2", follower_accel_mps2, n)
    present = (
        np.isfinite(gap) if leader_present is None else np.asarray(leader_present, dtype=bool)
    )
    lane = np.ones(n, bool) if same_lane is None else np.asarray(same_lane, dtype=bool)
    excluded = np.zeros(n, bool) if exclude is None else np.asarray(exclude, dtype=bool)
    for name, mask in (("leader_present", present), ("same_lane", lane), ("exclude", excluded)):
        if mask.shape != (n,):
            raise DataFormatError(f"{name} has shape {mask.shape}, expected ({n},)")

    following = present & lane & np.isfinite(gap) & np.isfinite(v_lead)
    following &= ~_dilate(excluded, t, rule.exclusion_margin_s)
    # Time since the start of the current stretch of following.
    starts = following & ~np.concatenate(([False], following[:-1]))
    stretch = np.cumsum(starts)
    start_time = t[starts]
    since = np.full(n, -np.inf)
    inside = following & (stretch > 0)
    since[inside] = t[inside] - start_time[stretch[inside] - 1]
    settled = since >= rule.settle_time_s - 1e-9

    with np.errstate(divide="ignore", invalid="ignore"):
        headway = np.where(v > 0.0, gap / v, np.inf)
    return (
        following
        & settled
        & (v >= rule.min_follower_speed_mps)
        & (np.abs(v_lead - v) <= rule.max_relative_speed_mps)
        & (np.abs(accel) <= rule.max_abs_accel_mps2)
        & (headway <= rule.max_time_headway_s)
        & (gap >= 0.0)
    )


def assign_speed_bands(
    *,
    speed_mps: Sequence[float] | np.ndarray | None = None,
    band_labels: Sequence[float] | np.ndarray | None = None,
    bands_kmh: Sequence[int] = PAPER_SPEED_BANDS_KMH,
    half_width_kmh: float = 5.0,
) -> np.ndarray:
    """Speed band centre [km/h] of each sample, NaN for samples in no band.

    Give exactly one of ``band_labels`` (the band of each sample, e.g. the experiment
    stage's nominal speed in km/h, NaN where none; every label must be one of
    ``bands_kmh``) or ``speed_mps`` (each sample goes to the nearest band centre if it
    lies within ``half_width_kmh`` of it).
    """
    bands = np.asarray(sorted(bands_kmh), dtype=float)
    if bands.size == 0:
        raise ConfigError("bands_kmh is empty; give at least one band centre in km/h")
    if (band_labels is None) == (speed_mps is None):
        raise ConfigError("give exactly one of speed_mps or band_labels")
    if band_labels is not None:
        labels = _as_1d("band_labels", band_labels)
        known = np.isnan(labels) | np.isin(labels, bands)
        if not known.all():
            bad = labels[~known][0]
            raise DataFormatError(f"band label {show_value(bad)} is not one of bands_kmh {tuple(bands_kmh)}")
        return labels
    check_scalar(half_width_kmh, "half_width_kmh", min_val=0.0, include_boundaries="neither", unit="km/h")
    speed_kmh = _as_1d("speed_mps", speed_mps) * MPS_TO_KMH
    nearest = bands[np.argmin(np.abs(speed_kmh[:, None] - bands[None, :]), axis=1)]
    return np.where(np.abs(speed_kmh - nearest) <= half_width_kmh, nearest, np.nan)


def time_headway_per_band(
    gap_m: Sequence[float] | np.ndarray,
    follower_speed_mps: Sequence[float] | np.ndarray,
    bands: Sequence[float] | np.ndarray,
    mask: Sequence[bool] | np.ndarray,
    *,
    min_samples: int = SteadyFollowingRule.min_samples,
) -> BandHeadways:
    """Mean time headway (net gap / follower speed) of the masked samples of each band.

    Args:
        gap_m: Net gap [m].
        follower_speed_mps: Follower speed [m/s].
        bands: Band centre [km/h] per sample (NaN: no band), from :func:`assign_speed_bands`.
        mask: Selected samples, from :func:`steady_following_mask`.
        min_samples: Fewest selected samples for a band to get a headway.
    """
    gap = _as_1d("gap_m", gap_m)
    n = len(gap)
    v = _as_1d("follower_speed_mps", follower_speed_mps, n)
    band = _as_1d("bands", bands, n)
    selected = np.asarray(mask, dtype=bool)
    if selected.shape != (n,):
        raise DataFormatError(f"mask has shape {selected.shape}, expected ({n},)")
    selected = selected & np.isfinite(band) & (v > 0.0)
    result = BandHeadways()
    for centre in np.unique(band[np.isfinite(band)]):
        chosen = selected & (band == centre)
        key = int(round(float(centre)))
        result.n_samples[key] = int(chosen.sum())
        if chosen.sum() >= min_samples:
            result.time_headway_s[key] = float(np.mean(gap[chosen] / v[chosen]))
    return result


def personal_time_headway(
    time_s: Sequence[float] | np.ndarray,
    gap_m: Sequence[float] | np.ndarray,
    follower_speed_mps: Sequence[float] | np.ndarray,
    leader_speed_mps: Sequence[float] | np.ndarray,
    *,
    band_labels: Sequence[float] | np.ndarray | None = None,
    bands_kmh: Sequence[int] = PAPER_SPEED_BANDS_KMH,
    half_width_kmh: float = 5.0,
    rule: SteadyFollowingRule = SteadyFollowingRule(),
    **mask_kwargs: object,
) -> BandHeadways:
    """T_p per band: the three steps of the module docstring in one call.

    ``mask_kwargs`` go to :func:`steady_following_mask` (``follower_accel_mps2``,
    ``leader_present``, ``same_lane``, ``exclude``). Bands come from ``band_labels`` when
    given, else from the follower speed.
    """
    mask = steady_following_mask(
        time_s, gap_m, follower_speed_mps, leader_speed_mps, rule=rule, **mask_kwargs
    )
    if band_labels is not None:
        bands = assign_speed_bands(band_labels=band_labels, bands_kmh=bands_kmh)
    else:
        bands = assign_speed_bands(
            speed_mps=follower_speed_mps, bands_kmh=bands_kmh, half_width_kmh=half_width_kmh
        )
    return time_headway_per_band(
        gap_m, follower_speed_mps, bands, mask, min_samples=rule.min_samples
    )


def fill_missing_bands(
    measured: Mapping[int, float], bands_kmh: Sequence[int] = PAPER_SPEED_BANDS_KMH
) -> dict[int, float]:
    """Complete a per-band headway map: a missing band takes the nearest measured band's
    value (the lower band on a tie), i.e. the headway is held constant beyond the
    measured speeds.

    Raises:
        DataFormatError: if no band is measured.
    """
    if not measured:
        raise DataFormatError("no band has a measured time headway; nothing to fill from")
    known = sorted(measured)
    return {
        int(band): float(measured[min(known, key=lambda k: (abs(k - band), k))])
        for band in bands_kmh
    }
