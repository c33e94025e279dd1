"""Metrics of one automated-driving run against a driver's preferences (validation, RL comparison).

Every function takes an episode table (``hwp.episode/1``, see docs/log-format.md) and the
driver's *true* preferences, so the same code scores the pilot P, the comparisons C1/C2
and RL agents.

Lateral preference error
    RMS, over the following phases (samples where the leader is settled in the ego lane),
    of the ego's lateral offset minus the path the driver would prefer under the same
    leader motion: the driver's lane-centre bias plus the Eq. 5 response with the driver's
    true alpha and tau (zero for unaffected drivers), without noise, bounded by the safe
    boundary, with a fresh history for every leader (:func:`preferred_lateral_path`).

Headway preference error
    Per stage, the absolute difference between the mean time headway over the stage's
    steady following (its last two case windows) and the driver's T_p of that band.

Safety
    Collision, safe-boundary crossings (samples and their share of the following time),
    minimum net gap and minimum time to collision (gap over closing speed, only while
    closing) during following.

Comfort
    RMS longitudinal jerk (finite difference of the acceleration) and peak lateral
    acceleration (speed times yaw rate) over the episode.

Preference mismatch index
    ``PMI = lateral_error / 0.10 m + mean headway error / 0.30 s + 10 * (collision +
    boundary share)``: the two preference errors in units of a just-noticeable
    difference (0.10 m is a typical standard deviation of lane position, 0.30 s a typical
    just-noticeable difference of headway in ACC studies) plus a safety penalty. It is a
    *simulation proxy* for how far the automation drives from the driver's preference
    (and so for the workload the paper measures with ECG), not a physiological measure.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd

from controllers.lateral import lateral_reference_trajectory, safe_lateral_bound_m
from hwp_env.errors import DataFormatError
from hwp_env.scenario import steady_following_window

__all__ = [
    "RunMetrics",
    "preferred_lateral_path",
    "run_metrics",
    "preference_mismatch_index",
    "LATERAL_SCALE_M",
    "HEADWAY_SCALE_S",
    "SAFETY_WEIGHT",
]

LATERAL_SCALE_M = 0.10
HEADWAY_SCALE_S = 0.30
SAFETY_WEIGHT = 10.0
_REQUIRED = ("time_s", "ego_lateral_offset_m", "leader_lateral_offset_m", "leader_settled",
             "time_headway_s", "gap_m", "ego_speed_mps", "leader_speed_mps", "ego_accel_mps2",
             "ego_heading_rad", "collision", "safe_boundary_crossed", "stage_index")


@dataclass(frozen=True)
class RunMetrics:
    """Metrics of one run; see the module docstring for the definitions."""

    lateral_error_m: float
    headway_error_s: tuple[float, ...]
    mean_headway_error_s: float
    collision: bool
    boundary_crossing_samples: int
    boundary_crossing_share: float
    min_gap_m: float
    min_ttc_s: float
    rms_jerk_mps3: float
    peak_lateral_accel_mps2: float
    preference_mismatch: float

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        for k, value in enumerate(out.pop("headway_error_s")):
            out[f"headway_error_stage{k}_s"] = value
        return out


def _following_runs(settled: np.ndarray) -> list[slice]:
    """Contiguous runs of samples with a settled leader (one per leader)."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], settled.astype(np.int8), [0]))))
    return [slice(a, b) for a, b in zip(edges[::2], edges[1::2])]


def preferred_lateral_path(data: pd.DataFrame, alpha: float, tau_s: float, *, bias_m: float = 0.0,
                           bound_m: float | None = None, sample_time_s: float | None = None) -> np.ndarray:
    """The lateral offset the driver would prefer at every sample (NaN outside following).

    Args:
        data: an episode table.
        alpha, tau_s: the driver's true Eq. 5 parameters (0, 0 for an unaffected driver).
        bias_m: the driver's own lane centre [m] (+ left).
        bound_m: bound of the response (default: the safe bound of a 3.75 m lane and a
            2.1 m wide ego, 0.625 m; see :func:`controllers.lateral.safe_lateral_bound_m`).
        sample_time_s: the log's sample time (default: from ``time_s``).
    """
    t = data["time_s"].to_numpy(dtype=float)
    dt = sample_time_s or float(np.median(np.diff(t)))
    if bound_m is None:
        bound_m = safe_lateral_bound_m(3.75, 2.1)
    out = np.full(t.size, np.nan)
    leader = data["leader_lateral_offset_m"].to_numpy(dtype=float)
    for run in _following_runs(data["leader_settled"].to_numpy(dtype=bool)):
        response = lateral_reference_trajectory(leader[run], alpha, tau_s, sample_time_s=dt, bound_m=bound_m)
        out[run] = bias_m + response
    return out


def run_metrics(data: pd.DataFrame, cases: Sequence[Mapping[str, Any]], time_headway_s: Mapping[int, float],
                alpha: float, tau_s: float, *, bias_m: float = 0.0,
                stage_speeds_kmh: Sequence[float] = (90.0, 100.0, 110.0, 120.0),
                lane_width_m: float = 3.75, ego_width_m: float = 2.1) -> RunMetrics:
    """All metrics of one FollowingDriving run against the driver's true preferences.

    Args:
        data: the episode table.
        cases: its case labels (``metadata["cases"]``).
        time_headway_s: the driver's true T_p per band speed [km/h -> s].
        alpha, tau_s, bias_m: the driver's true lateral preference (see
            :func:`preferred_lateral_path`).
        stage_speeds_kmh: the band of each stage (the log's ``config["stage_speeds_kmh"]``).
        lane_width_m, ego_width_m: the logged scenario's sizes (they set the safe bound).
    """
    missing = [c for c in _REQUIRED if c not in data.columns]
    if missing:
        raise DataFormatError(f"episode table lacks column(s) {missing}; is it an hwp.episode/1 log?")
    t = data["time_s"].to_numpy(dtype=float)
    dt = float(np.median(np.diff(t)))
    settled = data["leader_settled"].to_numpy(dtype=bool)
    if not settled.any():
        raise DataFormatError("the episode has no following phase (no settled leader); "
                              "metrics need a FollowingDriving episode")
    y = data["ego_lateral_offset_m"].to_numpy(dtype=float)
    preferred = preferred_lateral_path(data, alpha, tau_s, bias_m=bias_m, sample_time_s=dt,
                                       bound_m=safe_lateral_bound_m(lane_width_m, ego_width_m))
    lateral_error = float(np.sqrt(np.nanmean((y[settled] - preferred[settled]) ** 2)))

    headway = data["time_headway_s"].to_numpy(dtype=float)
    bands = sorted(time_headway_s)
    errors = []
    for k, speed in enumerate(stage_speeds_kmh):
        start, end = steady_following_window(cases, k)
        window = (t >= start) & (t <= end)
        wanted = float(np.interp(speed, bands, [time_headway_s[b] for b in bands]))
        errors.append(abs(float(np.nanmean(headway[window])) - wanted))

    gap = data["gap_m"].to_numpy(dtype=float)
    closing = data["ego_speed_mps"].to_numpy(dtype=float) - data["leader_speed_mps"].to_numpy(dtype=float)
    following_gap = gap[settled]
    ttc = np.where(closing[settled] > 0.01, following_gap / np.maximum(closing[settled], 0.01), np.inf)
    crossings = data["safe_boundary_crossed"].to_numpy(dtype=bool)
    accel = data["ego_accel_mps2"].to_numpy(dtype=float)
    jerk = np.diff(accel[1:]) / dt  # row 0 is the reset state
    yaw_rate = np.diff(data["ego_heading_rad"].to_numpy(dtype=float)) / dt
    lateral_accel = data["ego_speed_mps"].to_numpy(dtype=float)[1:] * yaw_rate
    collision = bool(data["collision"].any())
    share = float(crossings[settled].mean())
    min_ttc = float(np.min(ttc)) if np.isfinite(ttc).any() else math.nan
    metrics = dict(
        lateral_error_m=lateral_error,
        headway_error_s=tuple(errors),
        mean_headway_error_s=float(np.mean(errors)),
        collision=collision,
        boundary_crossing_samples=int(crossings.sum()),
        boundary_crossing_share=share,
        min_gap_m=float(np.nanmin(following_gap)),
        min_ttc_s=min_ttc,
        rms_jerk_mps3=float(np.sqrt(np.mean(jerk ** 2))) if jerk.size else 0.0,
        peak_lateral_accel_mps2=float(np.max(np.abs(lateral_accel))) if lateral_accel.size else 0.0,
    )
    metrics["preference_mismatch"] = preference_mismatch_index(
        lateral_error, metrics["mean_headway_error_s"], collision, share)
    return RunMetrics(**metrics)


def preference_mismatch_index(lateral_error_m: float, mean_headway_error_s: float,
                              collision: bool, boundary_crossing_share: float) -> float:
    """The documented preference mismatch index (see the module docstring)."""
    return (lateral_error_m / LATERAL_SCALE_M + mean_headway_error_s / HEADWAY_SCALE_S
            + SAFETY_WEIGHT * (float(collision) + boundary_crossing_share))
