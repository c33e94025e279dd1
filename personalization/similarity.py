"""Trajectory similarity and the affected-case test (paper section 2.2.2, Eq. 1 and 2).

A *case* is one lateral offset of the leader (a cell of the paper's Fig. 5). Over the
case window both vehicles' trajectories are point sets in metres,

    Tr = {(v_mean * (t_k - t_0), y_k)}

with ``v_mean`` the ego's mean speed over the case, ``t_0`` the window start and ``y`` the
lateral offset from the lane centre. Their similarity is the Hausdorff distance

    H(A, B) = max(h(A, B), h(B, A)),   h(A, B) = max_a min_b ||a - b||     (Eq. 1, 2)

computed with :func:`scipy.spatial.distance.directed_hausdorff`.

**The affected test.** The paper compares ``H(Tr_e, Tr_l)`` with ``H(Tr_ref, Tr_l)``,
``Tr_ref`` the straight line at the mean lateral position of ``Tr_l``. A driver who copies
the leader has ``H(Tr_e, Tr_l)`` near 0, so a case is *affected* when the ego is closer
in shape to the leader than the straight line is: ``H(Tr_e, Tr_l) < H(Tr_ref, Tr_l)``
(``direction="closer"``, the default). The paper's text says "greater than"; that reading
is available as ``direction="farther"``.

**Response delay.** A follower copying the leader 1 s late on a 0.5 m offset has
``H(Tr_e, Tr_l) = 0.35 m``, more than the straight line's 0.29 m, and would count as
unaffected. The test therefore compares the ego with the leader's trajectory *delayed*
by the lag in ``[0, max_lag_s]`` (step ``lag_step_s``) that minimises the distance:
``H_e = min_L H(Tr_e, Tr_l(t - L))``. The delayed leader is
``y_l[max(k - round(L / Ts), 0)]`` on the ego's time grid, i.e. it holds its first
in-window offset before the window (the leader is centred there in our scenario), which
is the same delay convention as Eq. 5 (:func:`controllers.lateral.lateral_reference_trajectory`).
``H_ref`` is measured against the undelayed leader, as in the paper.

**Lateral alignment.** Drivers keep their own lane centre (a constant bias of a few
decimetres is common), which adds to ``H(Tr_e, Tr_l)`` and hides an exact copy. With
``align="mean"`` (default) the ego's trajectory is moved laterally so that its mean over
the case equals the (delayed) leader's; a driver copying the leader with any bias then
has ``H_e = 0``, and a scaled copy ``alpha * l`` has ``H_e = (1 - alpha) H_ref``, so the
noise-free test detects every ``alpha > 0``. ``align="none"`` compares raw offsets.

**Point density.** ``directed_hausdorff`` costs up to ``O(n^2)``; the point sets are the
case samples decimated to at most ``point_rate_hz`` (10 Hz by default), and the
decimation changes ``H`` by at most the lateral motion between two kept samples. At
highway speed consecutive points are then ~2.5 m apart along the road. When every
lateral gap at matching times is smaller than that spacing, each point's nearest
neighbour in the other set is its same-time partner, so ``H`` equals the largest gap
exactly; the lag search uses this shortcut and calls ``directed_hausdorff`` for every
lag where it does not hold (e.g. at low speed). ``H_ref`` always uses
``directed_hausdorff``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.distance import directed_hausdorff

from controllers.lateral import delay_samples
from hwp_env.errors import ConfigError, DataFormatError

__all__ = [
    "ALIGNMENTS",
    "DIRECTIONS",
    "AffectedTest",
    "CaseSimilarity",
    "case_similarity",
    "hausdorff_distance",
    "trajectory_points",
]

#: Directions of the affected test: ``closer`` (H_e < H_ref, default) or ``farther``
#: (H_e > H_ref, the paper's literal wording).
DIRECTIONS: tuple[str, ...] = ("closer", "farther")

#: Lateral alignment of the ego before comparing: ``mean`` (default: the ego's mean offset
#: over the case is moved onto the leader's) or ``none`` (raw offsets, the paper's).
ALIGNMENTS: tuple[str, ...] = ("mean", "none")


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
    """Parameters of the lag-compensated affected test (see the module docstring).

    Attributes:
        direction: ``"closer"`` (affected when H_e < H_ref) or ``"farther"`` (H_e > H_ref).
        max_lag_s: Largest leader delay tried [s], in [0, 5].
        lag_step_s: Step of the tried delays [s], > 0 (rounded to whole samples).
        point_rate_hz: Largest point rate of the Hausdorff point sets [Hz], > 0.
    """

    direction: Literal["closer", "farther"] = "closer"
    align: Literal["mean", "none"] = "mean"
    max_lag_s: float = 2.0
    lag_step_s: float = 0.1
    point_rate_hz: float = 10.0

    def __post_init__(self) -> None:
        if self.align not in ALIGNMENTS:
            raise ConfigError(f"AffectedTest.align = {self.align!r} is not one of {ALIGNMENTS}")
        if self.direction not in DIRECTIONS:
            raise ConfigError(
                f"AffectedTest.direction = {self.direction!r} is not one of {DIRECTIONS}"
            )
        for name, low, high in (("max_lag_s", 0.0, 5.0),):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and low <= value <= high):
                raise ConfigError(f"AffectedTest.{name} = {value!r} is out of range [{low}, {high}] s")
        for name, unit in (("lag_step_s", "s"), ("point_rate_hz", "Hz")):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ConfigError(f"AffectedTest.{name} = {value!r} is out of range (0, inf) {unit}")


@dataclass(frozen=True)
class CaseSimilarity:
    """Result of the affected test on one case.

    Attributes:
        h_ego_leader_m: ``min_L H(Tr_e, Tr_l delayed by L)`` [m].
        h_reference_leader_m: ``H(Tr_ref, Tr_l)`` [m].
        lag_s: The minimising delay L [s] (the smallest on a tie).
        h_ego_leader_no_lag_m: ``H(Tr_e, Tr_l)`` without delay (the paper's raw value) [m].
        affected: The test's verdict.
    """

    h_ego_leader_m: float
    h_reference_leader_m: float
    lag_s: float
    h_ego_leader_no_lag_m: float
    affected: bool


def case_similarity(
    ego_offset_m: ArrayLike,
    leader_offset_m: ArrayLike,
    mean_speed_mps: float,
    *,
    sample_time_s: float,
    test: AffectedTest = AffectedTest(),
) -> CaseSimilarity:
    """The lag-compensated affected test on one case window.

    Args:
        ego_offset_m: Ego lateral offset from its lane centre per sample [m], shape (n,).
        leader_offset_m: Leader lateral offset from its lane centre per sample [m], (n,).
        mean_speed_mps: Ego mean speed over the window [m/s] (the x scale of the points).
        sample_time_s: Sample time of the arrays [s], > 0.
        test: Test parameters.

    Returns:
        Both distances, the lag and the verdict.

    Raises:
        DataFormatError: The arrays are not 1-D, differ in length, have fewer than 2
            samples or contain NaN/inf; the speed is negative or not finite.
        ConfigError: ``sample_time_s`` is not positive.
    """
    ego = np.asarray(ego_offset_m, dtype=float)
    leader = np.asarray(leader_offset_m, dtype=float)
    if ego.ndim != 1 or leader.ndim != 1 or ego.shape != leader.shape:
        raise DataFormatError(
            f"ego and leader offsets must be 1-D arrays of equal length, got shapes "
            f"{ego.shape} and {leader.shape}"
        )
    if ego.shape[0] < 2:
        raise DataFormatError(f"a case needs at least 2 samples, got {ego.shape[0]}")
    if not (np.all(np.isfinite(ego)) and np.all(np.isfinite(leader))):
        raise DataFormatError("ego or leader offsets contain NaN or inf values")
    if not (math.isfinite(mean_speed_mps) and mean_speed_mps >= 0.0):
        raise DataFormatError(f"mean_speed_mps = {mean_speed_mps!r} must be finite and >= 0")
    if not (math.isfinite(sample_time_s) and sample_time_s > 0.0):
        raise ConfigError(f"sample_time_s = {sample_time_s!r} is out of range (0, inf) s")

    n = ego.shape[0]
    stride = max(1, int(round(1.0 / (test.point_rate_hz * sample_time_s))))
    kept = np.arange(0, n, stride)
    x = mean_speed_mps * sample_time_s * kept
    leader_points = np.column_stack((x, leader[kept]))
    reference_points = np.column_stack((x, np.full(kept.shape, leader.mean())))
    h_reference = hausdorff_distance(reference_points, leader_points)

    n_lags = int(math.floor(test.max_lag_s / test.lag_step_s + 1e-9)) + 1
    lags_s = np.arange(n_lags) * test.lag_step_s
    delays = np.unique(delay_samples(lags_s, sample_time_s))  # starts with 0
    delayed = leader[np.maximum(kept[None, :] - delays[:, None], 0)]  # (lags, points)
    ego_y = np.broadcast_to(ego[kept], delayed.shape)
    if test.align == "mean":
        ego_y = ego_y - ego[kept].mean() + delayed.mean(axis=1, keepdims=True)
    # Exact shortcut: if every lateral gap at matching times is below the point spacing
    # along the road, each point's nearest neighbour is its same-time partner, so H is
    # the largest gap. Otherwise directed_hausdorff decides.
    spacing = float(x[1] - x[0]) if x.size > 1 else 0.0
    h = np.max(np.abs(ego_y - delayed), axis=1)
    for i in np.nonzero(h >= spacing)[0]:
        h[i] = hausdorff_distance(np.column_stack((x, ego_y[i])), np.column_stack((x, delayed[i])))
    best = int(np.argmin(h))
    best_h, best_delay, h_no_lag = float(h[best]), int(delays[best]), float(h[0])
    if test.direction == "closer":
        affected = best_h < h_reference
    else:
        affected = best_h > h_reference
    return CaseSimilarity(
        h_ego_leader_m=best_h,
        h_reference_leader_m=h_reference,
        lag_s=best_delay * sample_time_s,
        h_ego_leader_no_lag_m=h_no_lag,
        affected=bool(affected),
    )
