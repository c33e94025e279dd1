"""Metrics of one automated-driving run against a driver's preferences (validation, RL comparison).

Every function takes an episode table (``hwp.episode/1``) and the driver's preferences, so
the same code scores the pilot P, the comparisons C1/C2 and RL agents: the lateral
preference error against the driver's preferred path (:func:`preferred_lateral_path`),
the headway error per stage, safety (collision, safe-boundary crossings, minimum gap and
TTC), comfort (RMS jerk, peak lateral acceleration) and the preference distance.
Definitions: ``docs/validation.md``.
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
from hwp_env.scenario import STEADY_CASES, steady_following_window
from hwp_env.units import PAPER_SPEED_BANDS_KMH

__all__ = [
    "RunMetrics",
    "check_following_table",
    "preferred_lateral_path",
    "run_metrics",
    "safety_and_comfort",
    "steady_headways_s",
    "preference_distance",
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
    preference_distance: float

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


def check_following_table(data: pd.DataFrame) -> np.ndarray:
    """Check an episode table for the metrics; returns the settled-leader mask.

    Raises:
        DataFormatError: a column is missing or the episode has no following phase.
    """
    missing = [c for c in _REQUIRED if c not in data.columns]
    if missing:
        raise DataFormatError(f"episode table lacks column(s) {missing}; is it an hwp.episode/1 log?")
    settled = data["leader_settled"].to_numpy(dtype=bool)
    if not settled.any():
        raise DataFormatError("the episode has no following phase (no settled leader); "
                              "metrics need a FollowingDriving episode")
    return settled


def steady_headways_s(data: pd.DataFrame, cases: Sequence[Mapping[str, Any]], n_stages: int,
                      n_cases: int | None = STEADY_CASES) -> list[float]:
    """Mean time headway of each stage over its steady following [s]: its last ``n_cases``
    case windows (``None``: all of them, from the first case's start to the last one's end)."""
    t = data["time_s"].to_numpy(dtype=float)
    headway = data["time_headway_s"].to_numpy(dtype=float)
    means = []
    for k in range(n_stages):
        start, end = steady_following_window(cases, k, len(cases) if n_cases is None else n_cases)
        window = (t >= start) & (t <= end)
        means.append(float(np.nanmean(headway[window])) if np.isfinite(headway[window]).any() else math.nan)
    return means


def safety_and_comfort(data: pd.DataFrame, settled: np.ndarray) -> dict[str, Any]:
    """Collision, safe-boundary crossings, minimum gap and TTC while following, RMS jerk and
    peak lateral acceleration over the episode (definitions: ``docs/validation.md``)."""
    t = data["time_s"].to_numpy(dtype=float)
    dt = float(np.median(np.diff(t)))
    gap = data["gap_m"].to_numpy(dtype=float)
    closing = data["ego_speed_mps"].to_numpy(dtype=float) - data["leader_speed_mps"].to_numpy(dtype=float)
    following_gap = gap[settled]
    ttc = np.where(closing[settled] > 0.01, following_gap / np.maximum(closing[settled], 0.01), np.inf)
    crossings = data["safe_boundary_crossed"].to_numpy(dtype=bool)
    accel = data["ego_accel_mps2"].to_numpy(dtype=float)
    jerk = np.diff(accel[1:]) / dt  # row 0 is the reset state
    yaw_rate = np.diff(data["ego_heading_rad"].to_numpy(dtype=float)) / dt
    lateral_accel = data["ego_speed_mps"].to_numpy(dtype=float)[1:] * yaw_rate
    return dict(
        collision=bool(data["collision"].any()),
        boundary_crossing_samples=int(crossings.sum()),
        boundary_crossing_share=float(crossings[settled].mean()),
        min_gap_m=float(np.nanmin(following_gap)),
        min_ttc_s=float(np.min(ttc)) if np.isfinite(ttc).any() else math.nan,
        rms_jerk_mps3=float(np.sqrt(np.mean(jerk ** 2))) if jerk.size else 0.0,
        peak_lateral_accel_mps2=float(np.max(np.abs(lateral_accel))) if lateral_accel.size else 0.0,
    )


def run_metrics(data: pd.DataFrame, cases: Sequence[Mapping[str, Any]], time_headway_s: Mapping[int, float],
                alpha: float, tau_s: float, *, bias_m: float = 0.0,
                stage_speeds_kmh: Sequence[float] = PAPER_SPEED_BANDS_KMH,
                lane_width_m: float = 3.75, ego_width_m: float = 2.1) -> RunMetrics:
    """All metrics of one FollowingDriving run against the driver's (Eq. 5) preferences.

    Args:
        data: the episode table.
        cases: its case labels (``metadata["cases"]``).
        time_headway_s: the driver's true T_p per band speed [km/h -> s].
        alpha, tau_s, bias_m: the driver's true lateral preference (see
            :func:`preferred_lateral_path`).
        stage_speeds_kmh: the band of each stage (the log's ``config["stage_speeds_kmh"]``).
        lane_width_m, ego_width_m: the logged scenario's sizes (they set the safe bound).
    """
    settled = check_following_table(data)
    t = data["time_s"].to_numpy(dtype=float)
    y = data["ego_lateral_offset_m"].to_numpy(dtype=float)
    preferred = preferred_lateral_path(data, alpha, tau_s, bias_m=bias_m, sample_time_s=float(np.median(np.diff(t))),
                                       bound_m=safe_lateral_bound_m(lane_width_m, ego_width_m))
    lateral_error = float(np.sqrt(np.nanmean((y[settled] - preferred[settled]) ** 2)))
    bands = sorted(time_headway_s)
    wanted = [float(np.interp(speed, bands, [time_headway_s[b] for b in bands])) for speed in stage_speeds_kmh]
    errors = [abs(kept - want) for kept, want in zip(steady_headways_s(data, cases, len(stage_speeds_kmh)), wanted)]
    metrics = dict(lateral_error_m=lateral_error, headway_error_s=tuple(errors),
                   mean_headway_error_s=float(np.mean(errors)), **safety_and_comfort(data, settled))
    metrics["preference_distance"] = preference_distance(
        lateral_error, metrics["mean_headway_error_s"], metrics["collision"], metrics["boundary_crossing_share"])
    return RunMetrics(**metrics)


def preference_distance(lateral_error_m: float, mean_headway_error_s: float,
                        collision: bool, boundary_crossing_share: float) -> float:
    """Distance to a preferred behaviour: errors in just-noticeable differences plus safety.

    ``lateral / 0.10 m + headway / 0.30 s + 10 (collision + boundary share)``.
    """
    return (lateral_error_m / LATERAL_SCALE_M + mean_headway_error_s / HEADWAY_SCALE_S
            + SAFETY_WEIGHT * (float(collision) + boundary_crossing_share))
