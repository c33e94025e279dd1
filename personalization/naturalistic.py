"""Naturalistic car following: the leader lateral-influence analysis of a highD recording.

Paper section 2.1 (Fig. 1): in one highD recording about 40% of the followers move
laterally with their leader, about 1 s later. :func:`analyse_recording` reproduces that
on any :class:`~personalization.highd.HighDRecording`: :func:`extract_following_pairs`
finds every stretch of car following (:class:`FollowingRule`); :func:`analyse_pair` runs
on each the pipeline's affected test (:func:`personalization.similarity.case_similarity`),
the cross-correlation lag (:func:`response_lag`) and both alpha/tau fits
(:mod:`personalization.lateral_fit`, unclipped); :func:`summarise` gives the shares of
affected pairs and followers and the distributions of lag, alpha and tau. The rules and
measured figures are in ``docs/highd.md`` ("Car following and the analysis").
"""


from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from hwp_env.checks import check_scalar
from hwp_env.errors import ConfigError, DataFormatError
from personalization.highd import HighDRecording
from personalization.lateral_fit import LateralCase, fit_cases_grid, fit_pooled
from personalization.similarity import AffectedTest, case_similarity

__all__ = [
    "PAIR_COLUMNS",
    "FollowingPair",
    "FollowingRule",
    "LagEstimate",
    "NaturalisticConfig",
    "NaturalisticResult",
    "analyse_pair",
    "analyse_recording",
    "clearest_pair",
    "extract_following_pairs",
    "response_lag",
    "summarise",
]


@dataclass(frozen=True)
class FollowingRule:
    """What counts as car following (section 2.1).

    Attributes:
        min_duration_s: Shortest stretch of following in the same lane [s] (paper: 10 s).
        lane_change_margin_s: Frames this close to a lane change of either vehicle are
            left out [s], >= 0.
    """

    min_duration_s: float = 10.0
    lane_change_margin_s: float = 3.0

    def __post_init__(self) -> None:
        check_scalar(self.min_duration_s, "FollowingRule.min_duration_s", min_val=0.0,
                     include_boundaries="neither", unit="s")
        check_scalar(self.lane_change_margin_s, "FollowingRule.lane_change_margin_s", min_val=0.0, unit="s")


@dataclass(frozen=True, eq=False)
class FollowingPair:
    """One car-following stretch: a follower behind one leader in one lane.

    Attributes:
        recording_id: The recording.
        follower_id, leader_id: highD vehicle ids.
        lane_id: The common ``laneId``.
        driving_direction: 1 or 2.
        frames: Frame numbers, shape (n,), consecutive.
        sample_time_s: Time between frames [s].
        follower_offset_m, leader_offset_m: Lateral offsets from the lane centre, + left [m].
        follower_speed_mps, leader_speed_mps: Speeds [m/s].
        follower_x_m, leader_x_m: Centre x in the recording frame [m].
    """

    recording_id: str
    follower_id: int
    leader_id: int
    lane_id: int
    driving_direction: int
    frames: np.ndarray = field(repr=False)
    sample_time_s: float
    follower_offset_m: np.ndarray = field(repr=False)
    leader_offset_m: np.ndarray = field(repr=False)
    follower_speed_mps: np.ndarray = field(repr=False)
    leader_speed_mps: np.ndarray = field(repr=False)
    follower_x_m: np.ndarray = field(repr=False)
    leader_x_m: np.ndarray = field(repr=False)

    @property
    def n_samples(self) -> int:
        return int(self.frames.shape[0])

    @property
    def duration_s(self) -> float:
        """``n_samples * sample_time_s`` [s]."""
        return self.n_samples * self.sample_time_s

    @property
    def time_s(self) -> np.ndarray:
        """Time since the first frame of the pair [s]."""
        return (self.frames - self.frames[0]) * self.sample_time_s


def _frames_to_lane_change(ids: np.ndarray, lanes: np.ndarray) -> np.ndarray:
    """Per row (sorted by id, frame, contiguous): frames to the nearest laneId change of that vehicle."""
    n = ids.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    rows = np.arange(n, dtype=np.int64)
    first = np.ones(n, dtype=bool)
    first[1:] = ids[1:] != ids[:-1]
    last = np.ones(n, dtype=bool)
    last[:-1] = ids[1:] != ids[:-1]
    change = np.zeros(n, dtype=bool)
    change[1:] = (lanes[1:] != lanes[:-1]) & ~first[1:]
    # Keys spaced so that no vehicle's change is ever the nearest for another vehicle.
    big = n + 1
    ordinal = np.cumsum(first) - 1
    key = rows + ordinal * 4 * big
    # Row r is "at" a change at row c when r is c (the first row in the new lane) or c - 1.
    since = np.where(change, key, np.where(first, key - 2 * big, -np.inf))
    since = np.maximum.accumulate(since)
    dist_back = key - since  # 0 at the first row in the new lane
    until_src = np.where(change, key - 1, np.where(last, key + 2 * big, np.inf))
    until = np.minimum.accumulate(until_src[::-1])[::-1]
    dist_fwd = until - key  # 0 at the last row in the old lane
    return np.minimum(dist_back, dist_fwd).astype(np.int64)


def _leader_rows(recording: HighDRecording, ids: np.ndarray, frames: np.ndarray,
                 preceding: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row (sorted by id, frame, contiguous): the row of its ``precedingId`` at the same
    frame (0 where none) and whether there is one.

    Raises:
        DataFormatError: A ``precedingId`` has no row at that frame.
    """
    n = ids.shape[0]
    size = int(max(ids.max(), recording.tracks_meta["id"].max(), preceding.max())) + 1
    start_row = np.full(size, -1, dtype=np.int64)
    first = np.ones(n, dtype=bool)
    first[1:] = ids[1:] != ids[:-1]
    start_row[ids[first]] = np.flatnonzero(first)
    start_frame = np.full(size, 0, dtype=np.int64)
    start_frame[ids[first]] = frames[first]
    count = np.zeros(size, dtype=np.int64)
    np.add.at(count, ids, 1)

    has_leader = preceding > 0
    leader = np.where(has_leader, preceding, 0)
    leader_row = start_row[leader] + (frames - start_frame[leader])
    exists = has_leader & (start_row[leader] >= 0) & (frames >= start_frame[leader]) & \
        (frames - start_frame[leader] < count[leader])
    if np.any(has_leader & ~exists):
        i = int(np.flatnonzero(has_leader & ~exists)[0])
        raise DataFormatError(
            f"{recording.recording_id}_tracks.csv: vehicle {int(ids[i])} has precedingId "
            f"{int(preceding[i])} at frame {int(frames[i])}, but that vehicle has no row at that frame"
        )
    return np.where(exists, leader_row, 0), exists


def extract_following_pairs(
    recording: HighDRecording, rule: FollowingRule = FollowingRule()
) -> list[FollowingPair]:
    """Every car-following stretch of the recording.

    A follower and its leader form a pair over every stretch of frames in which the
    follower's ``precedingId`` is the leader and both have the same ``laneId``, lasting at
    least ``rule.min_duration_s``; frames within ``rule.lane_change_margin_s`` of a lane
    change of either vehicle are left out. The series are both vehicles' lateral offsets
    (+ left), speeds and centre x at the recording's frame rate.

    Returns:
        Pairs sorted by follower id, then start frame.

    Raises:
        DataFormatError: A ``precedingId`` names a vehicle that is not in the recording
            at that frame.
    """
    tracks = recording.tracks
    ids = tracks["id"].to_numpy()
    frames = tracks["frame"].to_numpy()
    lanes = tracks["laneId"].to_numpy()
    preceding = tracks["precedingId"].to_numpy()
    offset = tracks["lateral_offset_m"].to_numpy()
    n = ids.shape[0]
    if n == 0:
        return []
    leader_row, exists = _leader_rows(recording, ids, frames, preceding)
    margin = int(math.ceil(rule.lane_change_margin_s * recording.frame_rate_hz - 1e-9))
    to_change = _frames_to_lane_change(ids, lanes)
    calm = to_change >= margin
    following = exists & (lanes[leader_row] == lanes) & calm & calm[leader_row] & \
        np.isfinite(offset) & np.isfinite(offset[leader_row])

    # Runs of consecutive rows with the same follower, leader and following flag.
    boundary = np.ones(n, dtype=bool)
    boundary[1:] = (ids[1:] != ids[:-1]) | (preceding[1:] != preceding[:-1]) | \
        (following[1:] != following[:-1])
    run_start = np.flatnonzero(boundary)
    run_end = np.append(run_start[1:], n)
    min_frames = int(math.ceil(rule.min_duration_s * recording.frame_rate_hz - 1e-9))
    keep = following[run_start] & (run_end - run_start >= min_frames)

    x_center = tracks["x_center_m"].to_numpy()
    speed = tracks["speed_mps"].to_numpy()
    direction = tracks["drivingDirection"].to_numpy()
    pairs = []
    for a, b in zip(run_start[keep], run_end[keep]):
        la = leader_row[a]
        lb = la + (b - a)
        pairs.append(FollowingPair(
            recording_id=recording.recording_id,
            follower_id=int(ids[a]), leader_id=int(preceding[a]), lane_id=int(lanes[a]),
            driving_direction=int(direction[a]), frames=frames[a:b].copy(),
            sample_time_s=recording.sample_time_s,
            follower_offset_m=offset[a:b].copy(), leader_offset_m=offset[la:lb].copy(),
            follower_speed_mps=speed[a:b].copy(), leader_speed_mps=speed[la:lb].copy(),
            follower_x_m=x_center[a:b].copy(), leader_x_m=x_center[la:lb].copy(),
        ))
    return pairs


@dataclass(frozen=True)
class LagEstimate:
    """Result of :func:`response_lag`.

    Attributes:
        lag_s: Delay of the follower behind the leader at the correlation peak [s]
            (negative: the follower moves first); NaN when a series is constant.
        correlation: Normalised cross-correlation at the peak, in [-1, 1]; NaN likewise.
    """

    lag_s: float
    correlation: float


def response_lag(
    leader_offset_m: Any, follower_offset_m: Any, sample_time_s: float, max_lag_s: float = 3.0
) -> LagEstimate:
    """The follower's lateral response lag from the cross-correlation of the two series.

    ``r(L) = sum_k l'(k) f'(k + L) / sqrt(sum l'^2 sum f'^2)`` over the overlapping
    samples, ``l'`` and ``f'`` the mean-removed series, for every whole-sample ``L`` in
    ``[-max_lag_s, max_lag_s]``; the peak is refined by a parabola through it and its two
    neighbours (sub-sample lag).

    Args:
        leader_offset_m: Leader lateral offsets [m], shape (n,).
        follower_offset_m: Follower lateral offsets [m], shape (n,).
        sample_time_s: Sample time [s], > 0.
        max_lag_s: Largest lag searched [s], > 0.

    Raises:
        DataFormatError: The series are not 1-D, of equal length, finite, or shorter than
            three times the largest lag.
        ConfigError: A parameter is out of range.
    """
    leader = np.asarray(leader_offset_m, dtype=float)
    follower = np.asarray(follower_offset_m, dtype=float)
    if leader.ndim != 1 or leader.shape != follower.shape:
        raise DataFormatError(
            f"leader and follower offsets must be 1-D arrays of equal length, got shapes "
            f"{leader.shape} and {follower.shape}"
        )
    if not (np.all(np.isfinite(leader)) and np.all(np.isfinite(follower))):
        raise DataFormatError("leader or follower offsets contain NaN or inf values")
    check_scalar(sample_time_s, "response_lag.sample_time_s", min_val=0.0, include_boundaries="neither", unit="s")
    check_scalar(max_lag_s, "response_lag.max_lag_s", min_val=0.0, include_boundaries="neither", unit="s")
    n = leader.shape[0]
    m = int(round(max_lag_s / sample_time_s))
    if n < 3 * m or m < 1:
        raise DataFormatError(
            f"a lag of up to {max_lag_s} s needs at least {3 * max(m, 1)} samples, got {n}; "
            "lower max_lag_s or use longer pairs"
        )
    lp = leader - leader.mean()
    fp = follower - follower.mean()
    norm = math.sqrt(float(lp @ lp) * float(fp @ fp))
    if norm < 1e-12:
        return LagEstimate(math.nan, math.nan)
    full = np.correlate(fp, lp, mode="full")  # index n - 1 + L: sum_k f'(k + L) l'(k)
    lags = np.arange(-m, m + 1)
    r = full[n - 1 + lags] / norm
    i = int(np.argmax(r))
    shift = 0.0
    if 0 < i < len(r) - 1:
        denom = r[i - 1] - 2.0 * r[i] + r[i + 1]
        if denom < 0.0:
            shift = 0.5 * (r[i - 1] - r[i + 1]) / denom
    return LagEstimate(lag_s=float((lags[i] + shift) * sample_time_s), correlation=float(r[i]))


@dataclass(frozen=True)
class NaturalisticConfig:
    """Every choice of the naturalistic analysis (``docs/highd.md``).

    Attributes:
        rule: What counts as car following.
        affected_test: The personalization pipeline's affected test (its defaults: the
            follower's mean offset moved onto the leader's, which naturalistic drivers'
            personal lane positions need; ``align="none"`` compares raw offsets).
        max_lag_s: Largest cross-correlation lag searched [s].
        min_leader_motion_m: Leader peak-to-peak lateral motion below which a pair has no
            lateral stimulus [m].
    """

    rule: FollowingRule = FollowingRule()
    affected_test: AffectedTest = AffectedTest()
    max_lag_s: float = 3.0
    min_leader_motion_m: float = 0.1

    def __post_init__(self) -> None:
        if not isinstance(self.rule, FollowingRule):
            raise ConfigError(f"NaturalisticConfig.rule = {self.rule!r} must be a FollowingRule")
        if not isinstance(self.affected_test, AffectedTest):
            raise ConfigError(
                f"NaturalisticConfig.affected_test = {self.affected_test!r} must be an AffectedTest"
            )
        check_scalar(self.max_lag_s, "NaturalisticConfig.max_lag_s", min_val=0.0,
                     include_boundaries="neither", unit="s")
        check_scalar(self.min_leader_motion_m, "NaturalisticConfig.min_leader_motion_m", min_val=0.0, unit="m")
        if self.max_lag_s * 3 > self.rule.min_duration_s:
            raise ConfigError(
                f"NaturalisticConfig.max_lag_s = {self.max_lag_s} s needs pairs of at least "
                f"{3 * self.max_lag_s} s; raise rule.min_duration_s ({self.rule.min_duration_s} s) "
                "or lower max_lag_s"
            )


#: Columns of the per-pair table, in order.
PAIR_COLUMNS: tuple[str, ...] = (
    "recording_id", "follower_id", "leader_id", "lane_id", "driving_direction",
    "start_frame", "end_frame", "duration_s", "mean_speed_mps", "leader_motion_m",
    "follower_motion_m", "stimulus", "h_ego_leader_m", "h_ego_leader_no_lag_m",
    "h_reference_leader_m", "hausdorff_lag_s", "affected", "lag_s", "lag_correlation",
    "alpha_pooled", "tau_s_pooled", "rmse_m_pooled", "alpha_paper", "tau_s_paper",
    "rmse_m_paper",
)


def analyse_pair(pair: FollowingPair, config: NaturalisticConfig = NaturalisticConfig()) -> dict[str, Any]:
    """The per-pair row of :data:`PAIR_COLUMNS`: affected test, lag and both lateral fits.

    The whole pair is the case of the affected test. The fits are Eq. 5 from the
    follower's first offset without safe-boundary clipping (a human driver is not bounded
    by the pilot's safe boundaries).
    """
    ts = pair.sample_time_s
    ego, lead = pair.follower_offset_m, pair.leader_offset_m
    mean_speed = float(np.mean(pair.follower_speed_mps))
    similarity = case_similarity(ego, lead, mean_speed, sample_time_s=ts, test=config.affected_test)
    lag = response_lag(lead, ego, ts, config.max_lag_s)
    case = LateralCase(ego, lead, label=f"follower {pair.follower_id} behind {pair.leader_id}")
    pooled = fit_pooled([case], sample_time_s=ts)
    grid = fit_cases_grid([case], sample_time_s=ts)
    leader_motion = float(np.ptp(lead))
    return {
        "recording_id": pair.recording_id,
        "follower_id": pair.follower_id,
        "leader_id": pair.leader_id,
        "lane_id": pair.lane_id,
        "driving_direction": pair.driving_direction,
        "start_frame": int(pair.frames[0]),
        "end_frame": int(pair.frames[-1]),
        "duration_s": pair.duration_s,
        "mean_speed_mps": mean_speed,
        "leader_motion_m": leader_motion,
        "follower_motion_m": float(np.ptp(ego)),
        "stimulus": leader_motion >= config.min_leader_motion_m,
        "h_ego_leader_m": similarity.h_ego_leader_m,
        "h_ego_leader_no_lag_m": similarity.h_ego_leader_no_lag_m,
        "h_reference_leader_m": similarity.h_reference_leader_m,
        "hausdorff_lag_s": similarity.lag_s,
        "affected": similarity.affected,
        "lag_s": lag.lag_s,
        "lag_correlation": lag.correlation,
        "alpha_pooled": pooled.alpha,
        "tau_s_pooled": pooled.tau_s,
        "rmse_m_pooled": pooled.rmse_m,
        "alpha_paper": float(grid.alpha[0]),
        "tau_s_paper": float(grid.tau_s[0]),
        "rmse_m_paper": float(grid.rmse_m[0]),
    }


def _quartiles(values: pd.Series) -> dict[str, float]:
    v = values.dropna().to_numpy(float)
    if v.size == 0:
        return {"n": 0, "median": math.nan, "q1": math.nan, "q3": math.nan,
                "mean": math.nan, "min": math.nan, "max": math.nan}
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    return {"n": int(v.size), "median": float(med), "q1": float(q1), "q3": float(q3),
            "mean": float(v.mean()), "min": float(v.min()), "max": float(v.max())}


def summarise(pairs: pd.DataFrame) -> dict[str, Any]:
    """Recording summary from the per-pair table.

    Returns:
        ``n_pairs``, ``n_followers``, ``n_affected``, ``affected_share`` (of pairs),
        ``affected_follower_share`` (followers with an affected pair),
        ``n_pairs_with_stimulus``, ``affected_share_with_stimulus``,
        ``following_time_s`` (total), and ``lag_s``, ``alpha``, ``tau_s`` (pooled fit):
        dicts of ``n, median, q1, q3, mean, min, max`` over the affected pairs.
    """
    n = int(len(pairs))
    affected = pairs["affected"].to_numpy(bool) if n else np.zeros(0, bool)
    stimulus = pairs["stimulus"].to_numpy(bool) if n else np.zeros(0, bool)
    followers = pairs.groupby("follower_id")["affected"].any() if n else pd.Series(dtype=bool)
    hit = pairs[affected] if n else pairs
    return {
        "n_pairs": n,
        "n_followers": int(len(followers)),
        "n_affected": int(affected.sum()),
        "affected_share": float(affected.mean()) if n else math.nan,
        "affected_follower_share": float(followers.mean()) if len(followers) else math.nan,
        "n_pairs_with_stimulus": int(stimulus.sum()),
        "affected_share_with_stimulus": float(affected[stimulus].mean()) if stimulus.any() else math.nan,
        "following_time_s": float(pairs["duration_s"].sum()) if n else 0.0,
        "lag_s": _quartiles(hit["lag_s"]) if n else _quartiles(pd.Series(dtype=float)),
        "alpha": _quartiles(hit["alpha_pooled"]) if n else _quartiles(pd.Series(dtype=float)),
        "tau_s": _quartiles(hit["tau_s_pooled"]) if n else _quartiles(pd.Series(dtype=float)),
    }


def clearest_pair(pairs: pd.DataFrame) -> int | None:
    """Row index of the pair with the clearest response: the affected pair with the
    highest peak cross-correlation (None without an affected pair with a finite lag)."""
    if not len(pairs):
        return None
    candidates = pairs[pairs["affected"] & pairs["lag_correlation"].notna() & pairs["stimulus"]]
    if candidates.empty:
        candidates = pairs[pairs["affected"] & pairs["lag_correlation"].notna()]
    if candidates.empty:
        return None
    return int(candidates["lag_correlation"].idxmax())


@dataclass(frozen=True, eq=False)
class NaturalisticResult:
    """The analysis of one recording.

    Attributes:
        recording_id: The recording.
        config: The configuration used.
        pairs: The extracted pairs, in table order.
        table: One row per pair (:data:`PAIR_COLUMNS`).
        summary: :func:`summarise` of ``table``, plus ``recording_id``,
            ``frame_rate_hz``, ``n_vehicles`` and ``n_track_rows``.
    """

    recording_id: str
    config: NaturalisticConfig
    pairs: tuple[FollowingPair, ...] = field(repr=False)
    table: pd.DataFrame = field(repr=False)
    summary: dict[str, Any] = field(repr=False)

    def config_dict(self) -> dict[str, Any]:
        """The configuration as plain data (for reports)."""
        return asdict(self.config)


def analyse_recording(
    recording: HighDRecording, config: NaturalisticConfig = NaturalisticConfig()
) -> NaturalisticResult:
    """Extract every pair of ``recording`` and analyse it (:func:`analyse_pair`, :func:`summarise`)."""
    pairs = tuple(extract_following_pairs(recording, config.rule))
    rows = [analyse_pair(pair, config) for pair in pairs]
    table = pd.DataFrame(rows, columns=list(PAIR_COLUMNS))
    summary = {
        "recording_id": recording.recording_id,
        "frame_rate_hz": recording.frame_rate_hz,
        "n_vehicles": recording.n_vehicles,
        "n_track_rows": int(len(recording.tracks)),
        **summarise(table),
    }
    return NaturalisticResult(recording.recording_id, config, pairs, table, summary)
