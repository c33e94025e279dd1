"""Can a pair identify its IDM parameters? Bounds, block bootstrap, a standard check.

:func:`at_bound` flags fitted parameters that sit on a search bound; :func:`bootstrap_fit`
refits a pair with the squared errors of blocks of its samples resampled (moving blocks),
giving a percentile interval per parameter; :func:`standard_check` drives fitted sets
through steady following at 90 and 120 km/h and a leader braking at 3 m/s^2 with the batch
simulator of :mod:`personalization.idm_simulation`; :func:`truncation_study` refits long
pairs cut shorter (how the minimum pair duration was derived). Definitions, thresholds and
the measured table: ``docs/calibration.md``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from hwp_env.dynamics import IDM_EMERGENCY_DECEL_MPS2
from hwp_env.units import KMH
from personalization.car_following import CarFollowingPair
from personalization.idm_calibration import DEFAULT_BOUNDS, IDMCalibrator
from personalization.idm_simulation import SIM_NAMES, simulate_gaps

__all__ = [
    "AT_BOUND_FRACTION",
    "BOOTSTRAP_BLOCKS",
    "CHECK_LIMITS",
    "STUDY_DURATIONS_S",
    "STUDY_MIN_PAIR_S",
    "WIDE_INTERVAL_FRACTION",
    "CheckLimits",
    "assess",
    "at_bound",
    "block_weights",
    "bootstrap_fit",
    "identifiability_table",
    "identified",
    "interval",
    "standard_check",
    "summarise_truncation",
    "truncate_pair",
    "truncation_study",
]

#: A parameter is "at a bound" within this fraction of its search range of the bound.
AT_BOUND_FRACTION = 0.01
#: Blocks per pair in the moving-block bootstrap (each at least 1 s).
BOOTSTRAP_BLOCKS = 10
#: A parameter whose 90 % bootstrap interval spans more than this fraction of its search
#: range is not identified by the pair.
WIDE_INTERVAL_FRACTION = 0.5


def at_bound(values: Mapping[str, float], fitted: Sequence[str],
             bounds: Mapping[str, tuple[float, float]] | None = None) -> dict[str, str]:
    """Fitted parameters on a bound: name -> ``"lower"`` or ``"upper"`` (others left out)."""
    limits = {**DEFAULT_BOUNDS, **(bounds or {})}
    out = {}
    for name in fitted:
        lo, hi = limits[name]
        tol = AT_BOUND_FRACTION * (hi - lo)
        if values[name] <= lo + tol:
            out[name] = "lower"
        elif values[name] >= hi - tol:
            out[name] = "upper"
    return out


def block_weights(n_samples: int, rng: np.random.Generator, n_blocks: int = BOOTSTRAP_BLOCKS,
                  min_block: int = 10) -> np.ndarray:
    """Moving-block bootstrap multiplicities of ``n_samples`` samples.

    Blocks of ``max(min_block, n / n_blocks)`` consecutive samples start at uniformly
    drawn positions until ``n`` samples are drawn; a sample's weight is how many drawn
    blocks cover it. The weights sum to ``n`` (the last block is cut).
    """
    length = min(n_samples, max(min_block, round(n_samples / n_blocks)))
    weights = np.zeros(n_samples)
    drawn = 0
    while drawn < n_samples:
        start = int(rng.integers(0, n_samples - length + 1))
        take = min(length, n_samples - drawn)
        weights[start:start + take] += 1.0
        drawn += take
    return weights


def bootstrap_fit(pair: CarFollowingPair, calibrator: IDMCalibrator, n_resamples: int,
                  seed: int = 0) -> np.ndarray:
    """Refit ``pair`` on ``n_resamples`` block resamples: shape (n_resamples, 8), SIM_NAMES order.

    The closed loop always runs over the whole recorded leader; resampling acts on which
    samples' errors count and how often, so the trajectory stays continuous.
    """
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(n_resamples):
        fitted = calibrator.fit(pair, sample_weight=block_weights(pair.n_samples, rng))
        rows.append([fitted.calibrated_[n] for n in SIM_NAMES])
    return np.array(rows, dtype=float).reshape(n_resamples, len(SIM_NAMES))


def identified(values: Mapping[str, float], fitted: Sequence[str], intervals: Mapping[str, tuple[float, float]] | None,
               bounds: Mapping[str, tuple[float, float]] | None = None) -> dict[str, str]:
    """Why each fitted parameter is not identified: name -> reason ("" when identified).

    Not identified: on a search bound, or (with bootstrap ``intervals``) a 90 % interval
    wider than :data:`WIDE_INTERVAL_FRACTION` of the search range.
    """
    limits = {**DEFAULT_BOUNDS, **(bounds or {})}
    on_bound = at_bound(values, fitted, bounds)
    out = {}
    for name in fitted:
        lo, hi = limits[name]
        reason = f"at its {on_bound[name]} search bound" if name in on_bound else ""
        if not reason and intervals is not None and name in intervals:
            width = (intervals[name][1] - intervals[name][0]) / (hi - lo)
            if width > WIDE_INTERVAL_FRACTION:
                reason = f"bootstrap 90% interval spans {width:.0%} of the search range"
        out[name] = reason
    return out


@dataclass(frozen=True)
class CheckLimits:
    """When a fitted set behaves implausibly in the standard check (see docs/calibration.md).

    Attributes:
        min_headway_s: Realised steady time headway below this at 90 or 120 km/h.
        max_decel_mps2: Braking at least this hard: within 0.5 m/s^2 of the IDM law's
            emergency clip (``IDM_EMERGENCY_DECEL_MPS2`` = 9 m/s^2, a dry-road full brake),
            i.e. the set asked for a full brake or more to follow a leader braking at 3 m/s^2.
    """

    min_headway_s: float = 0.5
    max_decel_mps2: float = IDM_EMERGENCY_DECEL_MPS2 - 0.5


CHECK_LIMITS = CheckLimits()

_DT = 0.1
_SETTLE_S = 90.0
_BRAKE_MPS2 = 3.0


def _scenario(speed_mps: float, brake: bool) -> CarFollowingPair:
    """A synthetic leader: constant speed for ``_SETTLE_S``, then (``brake``) 3 m/s^2 to a stop.

    The follower starts at the leader's speed 2 s behind it; the "observed" gap is unused.
    """
    n_brake = round((speed_mps / _BRAKE_MPS2 + 10.0) / _DT) if brake else 0
    t = np.arange(round(_SETTLE_S / _DT) + n_brake + 1) * _DT
    v = np.full(t.size, speed_mps)
    if brake:
        v = np.maximum(speed_mps - _BRAKE_MPS2 * np.maximum(t - _SETTLE_S, 0.0), 0.0)
    x = 200.0 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * _DT)])
    gap = np.full(t.size, 2.0 * speed_mps)
    return CarFollowingPair("check", "check", t, x, v, x - 5.0 - gap, v.copy(), gap, 5.0)


def standard_check(theta: np.ndarray, limits: CheckLimits = CHECK_LIMITS) -> dict[str, np.ndarray]:
    """Drive parameter sets (rows of ``theta``, SIM_NAMES order) through the standard check.

    Returns arrays over the sets: ``headway_90_s`` and ``headway_120_s`` (median net gap /
    speed over the last 20 s of steady following; NaN when the follower is slower than the
    leader, i.e. does not follow), ``follows_120``, ``collision`` (gap <= 0 when the
    leader brakes from 90 km/h to a stop at 3 m/s^2), ``min_gap_brake_m``,
    ``max_decel_mps2`` (hardest braking from the leader's braking onset on) and
    ``implausible`` (collision, braking at ``limits.max_decel_mps2`` or harder, or a
    realised headway below ``limits.min_headway_s``).
    """
    theta = np.atleast_2d(np.asarray(theta, dtype=float)).T
    out: dict[str, np.ndarray] = {}
    tail = round(20.0 / _DT)
    for kmh in (90, 120):
        pair = _scenario(kmh * KMH, brake=False)
        gaps = simulate_gaps(pair, theta)
        x = pair.leader_position_m[:, None] - 5.0 - gaps
        v = np.diff(x, axis=0) / _DT
        headway = np.median(gaps[-tail:] / np.maximum(v[-tail:], 0.1), axis=0)
        follows = np.median(v[-tail:], axis=0) >= kmh * KMH - 0.5
        out[f"headway_{kmh}_s"] = np.where(follows, headway, np.nan)
        if kmh == 120:
            out["follows_120"] = follows
    pair = _scenario(90 * KMH, brake=True)
    gaps = simulate_gaps(pair, theta)
    x = pair.leader_position_m[:, None] - 5.0 - gaps
    v = np.diff(x, axis=0) / _DT
    # From the braking onset on: the settling from the 2 s start gap is not the test.
    onset = round(_SETTLE_S / _DT)
    decel = -np.diff(v[onset - 1:], axis=0).min(axis=0) / _DT
    out["collision"] = gaps.min(axis=0) <= 0.0
    out["min_gap_brake_m"] = gaps.min(axis=0)
    out["max_decel_mps2"] = decel
    low = np.nan_to_num(np.fmin(out["headway_90_s"], out["headway_120_s"]), nan=np.inf) < limits.min_headway_s
    out["implausible"] = out["collision"] | (decel >= limits.max_decel_mps2) | low
    return out


def truncate_pair(pair: CarFollowingPair, duration_s: float) -> CarFollowingPair:
    """The first ``duration_s`` seconds of ``pair``."""
    keep = pair.time_s - pair.time_s[0] <= duration_s + 1e-9
    return CarFollowingPair(
        f"{pair.pair_id}-first-{duration_s:g}s", pair.driver_id, pair.time_s[keep], pair.leader_position_m[keep],
        pair.leader_speed_mps[keep], pair.follower_position_m[keep], pair.follower_speed_mps[keep],
        pair.gap_m[keep], pair.vehicle_length_m, pair.source,
    )


def truncation_study(pairs: Sequence[CarFollowingPair], durations_s: Sequence[float],
                     make_calibrator: Callable[[], IDMCalibrator]) -> list[dict[str, float | str]]:
    """Fit every pair whole and cut to each duration; one row per (pair, duration).

    A row holds the fitted parameters, the parameters at a bound (``n_at_bound``), and
    ``full_rmspe``: the RMSPE of the cut fit simulated over the whole pair (how well the
    short stretch predicts the rest).
    """
    rows: list[dict[str, float | str]] = []
    for pair in pairs:
        for duration in [*durations_s, pair.duration_s]:
            if duration > pair.duration_s + 1e-9:
                continue
            calibrator = make_calibrator().fit(truncate_pair(pair, duration))
            values = calibrator.calibrated_
            rows.append({"pair_id": pair.pair_id, "duration_s": float(duration),
                         "whole": bool(duration == pair.duration_s), **values,
                         "n_at_bound": len(at_bound(values, calibrator.fitted_names_)),
                         "at_bound": " ".join(sorted(at_bound(values, calibrator.fitted_names_))),
                         "rmspe": calibrator.rmspe_, "full_rmspe": calibrator.rmspe(pair)})
    return rows


def interval(samples: np.ndarray, level: float = 0.9) -> np.ndarray:
    """Percentile interval of bootstrap ``samples`` (rows resamples): shape (2, columns)."""
    tail = 50.0 * (1.0 - level)
    return np.percentile(samples, [tail, 100.0 - tail], axis=0)


def identifiability_table(values: np.ndarray, fitted: Sequence[str],
                          boot: Sequence[np.ndarray | None] | None = None,
                          bounds: Mapping[str, tuple[float, float]] | None = None) -> list[dict[str, float | str]]:
    """Per fitted parameter over fits (rows of ``values``, SIM_NAMES order).

    Row keys: ``parameter``, ``n``, ``lower`` / ``upper`` (shares at a bound), ``median``,
    and with bootstrap samples (one (B, 8) array per fit, None to skip a fit)
    ``median_width`` (median 90 % interval width), ``median_width_frac`` (of the search
    range) and ``not_identified`` (share at a bound or wider than
    :data:`WIDE_INTERVAL_FRACTION`).
    """
    limits = {**DEFAULT_BOUNDS, **(bounds or {})}
    values = np.atleast_2d(np.asarray(values, dtype=float))
    rows: list[dict[str, float | str]] = []
    flags = [at_bound(dict(zip(SIM_NAMES, v)), fitted, bounds) for v in values]
    widths = None
    if boot is not None:
        widths = np.array([np.diff(interval(b), axis=0)[0] if b is not None else np.full(len(SIM_NAMES), np.nan)
                           for b in boot])
    for name in fitted:
        j = SIM_NAMES.index(name)
        lo, hi = limits[name]
        row: dict[str, float | str] = {
            "parameter": name, "n": len(values),
            "lower": float(np.mean([f.get(name) == "lower" for f in flags])),
            "upper": float(np.mean([f.get(name) == "upper" for f in flags])),
            "median": float(np.median(values[:, j])),
        }
        if widths is not None:
            w = widths[:, j]
            row["median_width"] = float(np.nanmedian(w))
            row["median_width_frac"] = float(np.nanmedian(w) / (hi - lo))
            unident = [name in f or (np.isfinite(wj) and wj / (hi - lo) > WIDE_INTERVAL_FRACTION)
                       for f, wj in zip(flags, w)]
            row["not_identified"] = float(np.mean(unident))
        rows.append(row)
    return rows


def assess(theta: np.ndarray, fitted: Sequence[str], boot: Sequence[np.ndarray | None] | None = None,
           bounds: Mapping[str, tuple[float, float]] | None = None) -> list[dict[str, object]]:
    """What a user should know about each fitted set (rows of ``theta``, SIM_NAMES order).

    One JSON-ready dict per set: ``not_identified`` (name -> reason, only the parameters
    not identified), ``interval_90`` (name -> [low, high], with bootstrap samples) and
    ``standard_check`` (the figures of :func:`standard_check` for the set).
    """
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    check = standard_check(theta)
    out: list[dict[str, object]] = []
    for i, row in enumerate(theta):
        samples = None if boot is None else boot[i]
        bands = None
        if samples is not None:
            lo_hi = interval(np.asarray(samples))
            bands = {n: (float(lo_hi[0, SIM_NAMES.index(n)]), float(lo_hi[1, SIM_NAMES.index(n)])) for n in fitted}
        reasons = identified(dict(zip(SIM_NAMES, row)), fitted, bands, bounds)
        entry: dict[str, object] = {"not_identified": {n: r for n, r in reasons.items() if r}}
        if bands is not None:
            entry["interval_90"] = {n: list(b) for n, b in bands.items()}
        entry["standard_check"] = {
            k: (bool(v[i]) if v.dtype == bool else (None if not np.isfinite(v[i]) else round(float(v[i]), 4)))
            for k, v in check.items()
        }
        out.append(entry)
    return out


#: Cut lengths of the duration study [s] and the shortest pair it cuts.
STUDY_DURATIONS_S: tuple[float, ...] = (2.0, 5.0, 10.0, 15.0, 20.0, 30.0, 45.0)
STUDY_MIN_PAIR_S = 45.0


def summarise_truncation(rows: Sequence[Mapping[str, object]],
                         fitted: Sequence[str] = SIM_NAMES) -> list[dict[str, float]]:
    """Per cut duration: the median deviation from the whole-pair fit (per parameter, as
    a fraction of its search range), parameters at a bound per fit and the quartiles of
    ``full_rmspe`` (the cut fit's error over the whole pair)."""
    whole = {r["pair_id"]: r for r in rows if r["whole"]}
    out = []
    for duration in sorted({float(r["duration_s"]) for r in rows if not r["whole"]}):  # type: ignore[arg-type]
        group = [r for r in rows if not r["whole"] and r["duration_s"] == duration]
        entry: dict[str, float] = {"duration_s": duration, "n": float(len(group))}
        for name in fitted:
            lo, hi = DEFAULT_BOUNDS[name]
            entry[name] = float(np.median([abs(float(r[name]) - float(whole[r["pair_id"]][name])) / (hi - lo)  # type: ignore[arg-type]
                                           for r in group]))
        entry["at_bound"] = float(np.mean([r["n_at_bound"] for r in group]))  # type: ignore[misc]
        q = np.percentile([float(r["full_rmspe"]) for r in group], [25, 50, 75])  # type: ignore[arg-type]
        entry.update(full_rmspe_q1=float(q[0]), full_rmspe=float(q[1]), full_rmspe_q3=float(q[2]))
        out.append(entry)
    return out
