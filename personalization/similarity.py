"""Trajectory similarity and the affected-case test (paper section 2.2.2, Eq. 1 and 2).

Over a case window both vehicles' trajectories are point sets in metres,
``Tr = {(v_mean * (t_k - t_0), y_k)}`` (:func:`trajectory_points`), compared by the
Hausdorff distance ``H(A, B) = max(h(A, B), h(B, A))`` (:func:`hausdorff_distance`).
:func:`case_similarity` is the affected test: a case is affected when the ego is closer
in shape to the leader than a straight line at the leader's mean offset is, by more
than a tolerance: ``H(Tr_ref, Tr_l) - H(Tr_e, Tr_l) > tie_tolerance_m``. The test
compensates the driver's response delay (the leader delayed by the best lag up to
``max_lag_s``) and, by default, the driver's own lane bias (``align="mean"``);
:class:`AffectedTest` holds its parameters. Every result also carries the paper-literal
verdict (raw offsets, no lag, affected when ``H(Tr_e, Tr_l) > H(Tr_ref, Tr_l)``).
:func:`cross_case_verdicts` applies the test to every (ego case, leader case) pair, the
input of the permutation null (:mod:`personalization.significance`). Why, the tolerance
and the exact shortcut that makes it fast: ``docs/personalization.md`` ("Affected cases").
"""


from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.distance import directed_hausdorff

from controllers.lateral import delay_samples
from hwp_env.checks import check_scalar
from hwp_env.errors import ConfigError, DataFormatError

__all__ = [
    "ALIGNMENTS",
    "DIRECTIONS",
    "TIE_TOLERANCE_M",
    "AffectedTest",
    "CaseSimilarity",
    "case_similarity",
    "cross_case_verdicts",
    "hausdorff_distance",
    "trajectory_points",
]

#: Directions of the affected test: ``closer`` (H_e < H_ref, default) or ``farther``
#: (H_e > H_ref, the paper's literal wording).
DIRECTIONS: tuple[str, ...] = ("closer", "farther")

#: Lateral alignment of the ego before comparing: ``mean`` (default: the ego's mean offset
#: over the case is moved onto the leader's) or ``none`` (raw offsets, the paper's).
ALIGNMENTS: tuple[str, ...] = ("mean", "none")

#: Default tie tolerance of the affected test [m]: ``|H_e - H_ref|`` up to this is "not
#: affected". A non-responder's mean-aligned log sits on the tie (a centred ego is the
#: reference line: ``H_e - H_ref`` is rounding, 1e-16 to 3e-9 m). 1 mm is 1/100 of the
#: 0.10 m just-noticeable lateral difference and 10^5 times that rounding; on the simulated
#: populations it changes 6 of 1600 case verdicts (5 mm would change 46).
TIE_TOLERANCE_M: float = 0.001


def hausdorff_distance(a: ArrayLike, b: ArrayLike) -> float:
    """Symmetric Hausdorff distance of two point sets (Eq. 1), in their units.

    Args:
        a: Points, shape (n, dims).
        b: Points, shape (m, dims), same ``dims``.

    Returns:
        ``max(h(a, b), h(b, a))``.

    Raises:
        DataFormatError: A set is empty, not 2-D, of different dimension or not finite.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    for name, points in (("a", a), ("b", b)):
        if points.ndim != 2 or points.shape[0] == 0:
            raise DataFormatError(
                f"point set {name} must have shape (n, dims) with n >= 1, got {points.shape}"
            )
        if not np.all(np.isfinite(points)):
            raise DataFormatError(f"point set {name} contains NaN or inf values")
    if a.shape[1] != b.shape[1]:
        raise DataFormatError(
            f"point sets have different dimensions: {a.shape[1]} and {b.shape[1]}"
        )
    # directed_hausdorff shuffles with a fixed seed: the result is exact and repeatable.
    return float(max(directed_hausdorff(a, b)[0], directed_hausdorff(b, a)[0]))


def trajectory_points(
    lateral_offset_m: ArrayLike, mean_speed_mps: float, sample_time_s: float
) -> np.ndarray:
    """Case trajectory as a point set: ``(mean_speed * t, y)`` with ``t`` from 0 [m].

    Args:
        lateral_offset_m: Lateral offset per sample [m], shape (n,).
        mean_speed_mps: Mean speed over the case [m/s], >= 0.
        sample_time_s: Sample time [s], > 0.

    Returns:
        Points, shape (n, 2), in metres.
    """
    y = np.asarray(lateral_offset_m, dtype=float)
    x = mean_speed_mps * sample_time_s * np.arange(y.shape[0])
    return np.column_stack((x, y))


@dataclass(frozen=True)
class AffectedTest:
    """Parameters of the lag-compensated affected test (``docs/personalization.md``).

    Attributes:
        direction: ``"closer"`` (affected when H_e < H_ref) or ``"farther"`` (H_e > H_ref).
        align: ``"mean"`` (the ego's mean offset over the case moved onto the delayed
            leader's, so a lane bias does not hide a copy) or ``"none"`` (raw offsets).
        max_lag_s: Largest leader delay tried [s], in [0, 5].
        lag_step_s: Step of the tried delays [s], > 0 (rounded to whole samples).
        point_rate_hz: Largest point rate of the Hausdorff point sets [Hz], > 0.
        tie_tolerance_m: A case is affected only when ``H_e`` beats ``H_ref`` by more than
            this [m], in [0, 0.05] (:data:`TIE_TOLERANCE_M`; 0 is the strict comparison).
    """

    direction: Literal["closer", "farther"] = "closer"
    align: Literal["mean", "none"] = "mean"
    max_lag_s: float = 2.0
    lag_step_s: float = 0.1
    point_rate_hz: float = 10.0
    tie_tolerance_m: float = TIE_TOLERANCE_M

    def __post_init__(self) -> None:
        if self.align not in ALIGNMENTS:
            raise ConfigError(f"AffectedTest.align = {self.align!r} is not one of {ALIGNMENTS}")
        if self.direction not in DIRECTIONS:
            raise ConfigError(
                f"AffectedTest.direction = {self.direction!r} is not one of {DIRECTIONS}"
            )
        check_scalar(self.max_lag_s, "AffectedTest.max_lag_s", min_val=0.0, max_val=5.0, unit="s")
        for name, unit in (("lag_step_s", "s"), ("point_rate_hz", "Hz")):
            check_scalar(getattr(self, name), f"AffectedTest.{name}", min_val=0.0,
                         include_boundaries="neither", unit=unit)
        check_scalar(self.tie_tolerance_m, "AffectedTest.tie_tolerance_m", min_val=0.0,
                     max_val=0.05, unit="m")


@dataclass(frozen=True)
class CaseSimilarity:
    """Result of the affected test on one case.

    Attributes:
        h_ego_leader_m: ``min_L H(Tr_e, Tr_l delayed by L)`` [m].
        h_reference_leader_m: ``H(Tr_ref, Tr_l)`` [m].
        lag_s: The minimising delay L [s] (the smallest on a tie).
        h_ego_leader_no_lag_m: ``H(Tr_e, Tr_l)`` without delay, aligned as the test [m].
        affected: The test's verdict.
        h_ego_leader_raw_m: ``H(Tr_e, Tr_l)`` of the raw offsets, no delay, no alignment
            (the paper's value) [m].
        paper_affected: The paper-literal verdict (section 2.2.2, strict):
            ``h_ego_leader_raw_m > h_reference_leader_m``.
    """

    h_ego_leader_m: float
    h_reference_leader_m: float
    lag_s: float
    h_ego_leader_no_lag_m: float
    affected: bool
    h_ego_leader_raw_m: float = math.nan
    paper_affected: bool = False


def _check_offsets(ego: np.ndarray, leader: np.ndarray) -> None:
    if ego.ndim != 1 or leader.ndim != 1 or ego.shape != leader.shape:
        raise DataFormatError(
            f"ego and leader offsets must be 1-D arrays of equal length, got shapes "
            f"{ego.shape} and {leader.shape}"
        )
    if ego.shape[0] < 2:
        raise DataFormatError(f"a case needs at least 2 samples, got {ego.shape[0]}")
    if not (np.all(np.isfinite(ego)) and np.all(np.isfinite(leader))):
        raise DataFormatError("ego or leader offsets contain NaN or inf values")


def case_similarity(
    ego_offset_m: ArrayLike,
    leader_offset_m: ArrayLike,
    mean_speed_mps: float,
    *,
    sample_time_s: float,
    test: AffectedTest = AffectedTest(),
) -> CaseSimilarity:
    """The lag-compensated affected test on one case window (and the paper-literal one).

    ``H_e`` is the smallest ``H(Tr_e, Tr_l)`` over the leader delayed by every lag of the
    test, ``y_l[max(k - d, 0)]`` (Eq. 5's delay convention); ``H_ref`` uses the undelayed
    leader. The case is affected when ``H_ref - H_e > test.tie_tolerance_m`` (``closer``)
    or ``H_e - H_ref > test.tie_tolerance_m`` (``farther``). The point sets are
    decimated to ``test.point_rate_hz``.

    Args:
        ego_offset_m: Ego lateral offset from its lane centre per sample [m], shape (n,).
        leader_offset_m: Leader lateral offset from its lane centre per sample [m], (n,).
        mean_speed_mps: Ego mean speed over the window [m/s] (the x scale of the points).
        sample_time_s: Sample time of the arrays [s], > 0.
        test: Test parameters.

    Returns:
        The distances, the lag and both verdicts.

    Raises:
        DataFormatError: The arrays are not 1-D, differ in length, have fewer than 2
            samples or contain NaN/inf; the speed is negative or not finite.
        ConfigError: ``sample_time_s`` is not positive.
    """
    ego = np.asarray(ego_offset_m, dtype=float)
    leader = np.asarray(leader_offset_m, dtype=float)
    _check_offsets(ego, leader)
    check_scalar(mean_speed_mps, "mean_speed_mps", min_val=0.0, unit="m/s", error=DataFormatError)
    check_scalar(sample_time_s, "sample_time_s", min_val=0.0, include_boundaries="neither", unit="s")
    return _similarity(ego, leader, float(mean_speed_mps), float(sample_time_s), test)


def _matched_hausdorff(x: np.ndarray, y_a: np.ndarray, y_b: np.ndarray, spacing: float) -> float:
    """``H`` of ``(x, y_a)`` and ``(x, y_b)``, exactly. If every lateral gap at matching
    times is below the point spacing along the road, each point's nearest neighbour is
    its same-time partner (any other point is at least one spacing away), so H is the
    largest gap; otherwise directed_hausdorff decides."""
    gap = float(np.max(np.abs(y_a - y_b)))
    if gap < spacing:
        return gap
    return hausdorff_distance(np.column_stack((x, y_a)), np.column_stack((x, y_b)))


def _similarity(ego: np.ndarray, leader: np.ndarray, mean_speed_mps: float,
                sample_time_s: float, test: AffectedTest) -> CaseSimilarity:
    """:func:`case_similarity` on checked arrays."""
    n = ego.shape[0]
    stride = max(1, int(round(1.0 / (test.point_rate_hz * sample_time_s))))
    kept = np.arange(0, n, stride)
    x = mean_speed_mps * sample_time_s * kept
    spacing = float(x[1] - x[0]) if x.size > 1 else 0.0
    leader_y = leader[kept]
    h_reference = _matched_hausdorff(x, np.full(kept.shape, leader.mean()), leader_y, spacing)
    h_raw = _matched_hausdorff(x, ego[kept], leader_y, spacing)

    n_lags = int(math.floor(test.max_lag_s / test.lag_step_s + 1e-9)) + 1
    lags_s = np.arange(n_lags) * test.lag_step_s
    delays = np.unique(delay_samples(lags_s, sample_time_s))  # starts with 0
    delayed = leader[np.maximum(kept[None, :] - delays[:, None], 0)]  # (lags, points)
    ego_y = np.broadcast_to(ego[kept], delayed.shape)
    if test.align == "mean":
        ego_y = ego_y - ego[kept].mean() + delayed.mean(axis=1, keepdims=True)
    h = np.max(np.abs(ego_y - delayed), axis=1)  # exact where below the spacing
    for i in np.nonzero(h >= spacing)[0]:
        h[i] = hausdorff_distance(np.column_stack((x, ego_y[i])), np.column_stack((x, delayed[i])))
    best = int(np.argmin(h))
    best_h, best_delay, h_no_lag = float(h[best]), int(delays[best]), float(h[0])
    margin = h_reference - best_h if test.direction == "closer" else best_h - h_reference
    return CaseSimilarity(
        h_ego_leader_m=best_h,
        h_reference_leader_m=h_reference,
        lag_s=best_delay * sample_time_s,
        h_ego_leader_no_lag_m=h_no_lag,
        affected=bool(margin > test.tie_tolerance_m),
        h_ego_leader_raw_m=h_raw,
        paper_affected=bool(h_raw > h_reference),
    )


def cross_case_verdicts(
    ego_cases: Sequence[ArrayLike],
    leader_cases: Sequence[ArrayLike],
    mean_speeds_mps: Sequence[float],
    *,
    sample_time_s: float,
    test: AffectedTest = AffectedTest(),
) -> np.ndarray:
    """The affected test of every ego case against every case's leader signal.

    Entry ``[i, j]`` is :func:`case_similarity` of ego case ``i`` against the leader of
    case ``j``, the windows aligned by time from their starts and trimmed to the shorter
    one, on ego case ``i``'s speed scale. The diagonal is the observed per-case verdicts;
    off the diagonal the leader signal is one the driver did not see during that case,
    which is what the permutation null of :mod:`personalization.significance` draws from.

    Args:
        ego_cases: Ego offsets per case [m], each 1-D with at least 2 samples.
        leader_cases: Leader offsets per case [m], as many as ``ego_cases``; case ``i``
            has as many samples as ego case ``i``.
        mean_speeds_mps: Ego mean speed per case [m/s].
        sample_time_s: Sample time [s], > 0.
        test: Test parameters.

    Returns:
        Verdicts, bool array of shape (n_cases, n_cases).

    Raises:
        DataFormatError: The lists differ in length, or a case is bad (see
            :func:`case_similarity`).
    """
    egos = [np.asarray(e, dtype=float) for e in ego_cases]
    leaders = [np.asarray(lead, dtype=float) for lead in leader_cases]
    speeds = [float(v) for v in mean_speeds_mps]
    if not len(egos) == len(leaders) == len(speeds):
        raise DataFormatError(
            f"got {len(egos)} ego cases, {len(leaders)} leader cases and {len(speeds)} speeds"
        )
    for ego, leader, speed in zip(egos, leaders, speeds):
        _check_offsets(ego, leader)
        check_scalar(speed, "mean_speed_mps", min_val=0.0, unit="m/s", error=DataFormatError)
    ts = check_scalar(sample_time_s, "sample_time_s", min_val=0.0, include_boundaries="neither",
                      unit="s")
    n = len(egos)
    verdicts = np.zeros((n, n), dtype=bool)
    for i, j in np.ndindex(n, n):
        m = min(egos[i].shape[0], leaders[j].shape[0])
        verdicts[i, j] = _similarity(egos[i][:m], leaders[j][:m], speeds[i], ts, test).affected
    return verdicts
