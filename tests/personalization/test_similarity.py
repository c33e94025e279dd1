"""Hausdorff distance and the lag-compensated affected test on synthetic cases."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic_trajectories import ou_noise, raised_cosine_offset

from hwp_env.errors import ConfigError, DataFormatError, HwpError
from personalization.similarity import (
    TIE_TOLERANCE_M,
    AffectedTest,
    case_similarity,
    cross_case_verdicts,
    hausdorff_distance,
    trajectory_points,
)

TS = 0.02
SPEED = 25.0


def delayed(signal, delay_s, gain=1.0, ts=TS):
    d = int(round(delay_s / ts))
    index = np.maximum(np.arange(signal.size) - d, 0)
    return gain * (signal[index] - signal[0]) + signal[0]


def brute_hausdorff(a, b):
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    return max(d.min(axis=1).max(), d.min(axis=0).max())


def test_hausdorff_matches_the_definition():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(40, 2)), rng.normal(size=(25, 2)) + 0.3
    assert hausdorff_distance(a, b) == pytest.approx(brute_hausdorff(a, b), abs=1e-12)
    assert hausdorff_distance(a, b) == hausdorff_distance(b, a)
    assert hausdorff_distance(a, a) == 0.0


def test_hausdorff_of_parallel_lines_is_their_separation():
    x = np.linspace(0, 100, 50)
    assert hausdorff_distance(np.c_[x, 0 * x], np.c_[x, 0 * x + 0.4]) == pytest.approx(0.4)


@pytest.mark.parametrize(
    ("a", "b", "match"),
    [
        (np.zeros((0, 2)), np.zeros((3, 2)), r"point set a must have shape \(n, dims\)"),
        (np.zeros((3, 2)), np.zeros(3), r"point set b must have shape"),
        (np.zeros((3, 2)), np.zeros((3, 3)), "different dimensions: 2 and 3"),
        (np.array([[0.0, np.nan]]), np.zeros((3, 2)), "point set a contains NaN"),
    ],
)
def test_hausdorff_rejects_bad_point_sets(a, b, match):
    with pytest.raises(DataFormatError, match=match):
        hausdorff_distance(a, b)


def test_trajectory_points_scale_time_by_speed():
    points = trajectory_points([0.1, 0.2, 0.3], 30.0, 0.5)
    np.testing.assert_allclose(points, [[0, 0.1], [15, 0.2], [30, 0.3]])


def test_paper_example_delayed_copy_needs_the_lag():
    """The issue's example: a 1 s late exact copy of a 0.5 m offset."""
    leader = raised_cosine_offset(0.5)
    ego = delayed(leader, 1.0)
    raw = case_similarity(ego, leader, SPEED, sample_time_s=TS, test=AffectedTest(max_lag_s=0.0))
    assert raw.h_ego_leader_m == pytest.approx(0.354, abs=0.005)
    assert raw.h_ego_leader_m > raw.h_reference_leader_m
    assert not raw.affected
    compensated = case_similarity(ego, leader, SPEED, sample_time_s=TS)
    assert compensated.affected
    assert compensated.h_ego_leader_m == pytest.approx(0.0, abs=1e-12)
    assert compensated.lag_s == pytest.approx(1.0)
    assert compensated.h_ego_leader_no_lag_m == pytest.approx(raw.h_ego_leader_m)
    assert compensated.h_reference_leader_m == pytest.approx(raw.h_reference_leader_m)


@pytest.mark.parametrize("magnitude_m", [0.2, 0.4, 0.6])
@pytest.mark.parametrize("delay_s", [0.0, 0.5, 1.3, 2.0])
def test_delayed_scaled_copies_are_affected(magnitude_m, delay_s):
    rng = np.random.default_rng(int(100 * magnitude_m + 10 * delay_s))
    leader = raised_cosine_offset(magnitude_m)
    ego = delayed(leader, delay_s, gain=0.9) + ou_noise(leader.size, 0.01, 4.0, rng)
    result = case_similarity(ego, leader, SPEED, sample_time_s=TS)
    assert result.affected
    assert result.lag_s == pytest.approx(delay_s, abs=0.31)
    assert result.h_ego_leader_m <= result.h_ego_leader_no_lag_m


@pytest.mark.parametrize("seed", range(4))
def test_a_driver_ignoring_the_leader_is_unaffected(seed):
    rng = np.random.default_rng(seed)
    leader = raised_cosine_offset(0.4)
    ego = ou_noise(leader.size, 0.03, 4.0, rng)
    raw = case_similarity(ego, leader, SPEED, sample_time_s=TS, test=AffectedTest(align="none"))
    assert not raw.affected
    assert raw.h_ego_leader_m > 1.5 * raw.h_reference_leader_m
    # Mean-aligned, a non-responder sits on the decision boundary: only noise moves it.
    aligned = case_similarity(ego, leader, SPEED, sample_time_s=TS)
    assert aligned.h_ego_leader_m == pytest.approx(aligned.h_reference_leader_m, abs=0.1)


def test_reference_distance_is_that_of_the_straight_line_at_the_mean():
    leader = raised_cosine_offset(0.5)
    result = case_similarity(np.zeros_like(leader), leader, SPEED, sample_time_s=TS)
    # 0.5 m offset, mean 2.5 m s / 12 s: the line is 0.5 - 0.208 m from the hold.
    assert result.h_reference_leader_m == pytest.approx(0.5 - 2.5 / 12 * 0.5 / 0.5, abs=2e-3)


def test_direction_farther_inverts_the_verdict():
    leader = raised_cosine_offset(0.5)
    ego = delayed(leader, 0.8)
    closer = case_similarity(ego, leader, SPEED, sample_time_s=TS)
    farther = case_similarity(ego, leader, SPEED, sample_time_s=TS,
                              test=AffectedTest(direction="farther"))
    assert closer.affected and not farther.affected
    assert closer.h_ego_leader_m == farther.h_ego_leader_m


def test_point_rate_only_thins_the_points():
    leader = raised_cosine_offset(0.5)
    ego = delayed(leader, 0.7, gain=0.6)
    coarse = case_similarity(ego, leader, SPEED, sample_time_s=TS)
    dense = case_similarity(ego, leader, SPEED, sample_time_s=TS,
                            test=AffectedTest(point_rate_hz=50.0))
    assert coarse.affected == dense.affected
    assert coarse.h_ego_leader_m == pytest.approx(dense.h_ego_leader_m, abs=0.01)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"direction": "greater"}, r"direction = 'greater' is not one of \('closer', 'farther'\)"),
        ({"align": "median"}, r"align = .median. is not one of \(.mean., .none.\)"),
        ({"max_lag_s": -1.0}, r"AffectedTest.max_lag_s = -1.0 is out of range \[0, 5\] s"),
        ({"lag_step_s": 0.0}, r"AffectedTest.lag_step_s = 0.0 is out of range \(0, inf\) s"),
        ({"point_rate_hz": float("nan")}, r"AffectedTest.point_rate_hz = nan must be finite"),
        ({"point_rate_hz": 0.0}, r"AffectedTest.point_rate_hz = 0.0 is out of range \(0, inf\) Hz$"),
        ({"tie_tolerance_m": 0.1}, r"AffectedTest.tie_tolerance_m = 0.1 is out of range \[0, 0.05\] m"),
    ],
)
def test_affected_test_rejects_bad_parameters(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        AffectedTest(**kwargs)


@pytest.mark.parametrize(
    ("ego", "leader", "error", "match"),
    [
        (np.zeros(10), np.zeros(9), DataFormatError, "1-D arrays of equal length"),
        (np.zeros(1), np.zeros(1), DataFormatError, "at least 2 samples, got 1"),
        (np.r_[0.0, np.nan, 0.0], np.zeros(3), DataFormatError, "contain NaN or inf"),
    ],
)
def test_case_similarity_rejects_bad_cases(ego, leader, error, match):
    with pytest.raises(error, match=match):
        case_similarity(ego, leader, SPEED, sample_time_s=TS)


def test_case_similarity_rejects_bad_speed_and_sample_time():
    with pytest.raises(DataFormatError, match=r"mean_speed_mps = -1.0 is out of range \[0, inf\) m/s"):
        case_similarity(np.zeros(5), np.zeros(5), -1.0, sample_time_s=TS)
    with pytest.raises(ConfigError, match=r"sample_time_s = 0.0 is out of range \(0, inf\) s"):
        case_similarity(np.zeros(5), np.zeros(5), SPEED, sample_time_s=0.0)


def brute_force_similarity(ego, leader, speed, test=AffectedTest()):
    """min over lags of hausdorff_distance on the point sets, without the shortcut."""
    kept = np.arange(0, ego.size, 5)
    x = speed * TS * kept
    best = np.inf
    for lag in np.arange(0, 21) * test.lag_step_s:
        shifted = leader[np.maximum(kept - int(round(lag / TS)), 0)]
        y = ego[kept] - ego[kept].mean() + shifted.mean()
        best = min(best, hausdorff_distance(np.c_[x, y], np.c_[x, shifted]))
    return best


@pytest.mark.parametrize("speed", [25.0, 2.0, 0.3])
def test_the_matching_time_shortcut_equals_directed_hausdorff(speed):
    """At 2 and 0.3 m/s the point spacing is below the lateral gaps: no shortcut there."""
    rng = np.random.default_rng(int(speed * 10))
    leader = raised_cosine_offset(0.6)
    ego = delayed(leader, 1.1, gain=0.7) + 0.3 + ou_noise(leader.size, 0.1, 4.0, rng)
    result = case_similarity(ego, leader, speed, sample_time_s=TS)
    assert result.h_ego_leader_m == pytest.approx(brute_force_similarity(ego, leader, speed), abs=1e-12)
    kept = np.arange(0, ego.size, 5)
    x = speed * TS * kept
    reference = hausdorff_distance(np.c_[x, np.full(x.shape, leader.mean())], np.c_[x, leader[kept]])
    raw = hausdorff_distance(np.c_[x, ego[kept]], np.c_[x, leader[kept]])
    assert result.h_reference_leader_m == pytest.approx(reference, abs=1e-12)
    assert result.h_ego_leader_raw_m == pytest.approx(raw, abs=1e-12)


def test_mean_alignment_ignores_a_lane_bias():
    leader = raised_cosine_offset(0.4)
    ego = delayed(leader, 0.9) - 0.3  # an exact copy, 0.3 m right of the lane centre
    aligned = case_similarity(ego, leader, SPEED, sample_time_s=TS)
    raw = case_similarity(ego, leader, SPEED, sample_time_s=TS, test=AffectedTest(align="none"))
    assert aligned.affected and aligned.h_ego_leader_m == pytest.approx(0.0, abs=1e-12)
    assert not raw.affected and raw.h_ego_leader_m == pytest.approx(0.3)


@pytest.mark.parametrize("alpha", [0.1, 0.5, 0.9])
def test_aligned_scaled_copy_is_closer_by_one_minus_alpha(alpha):
    leader = raised_cosine_offset(0.5)
    result = case_similarity(delayed(leader, 0.6, gain=alpha), leader, SPEED, sample_time_s=TS)
    assert result.affected
    assert result.h_ego_leader_m == pytest.approx((1 - alpha) * result.h_reference_leader_m, rel=0.02)


# ----------------------------------------------------------------- the tie and the paper's test


def scenario_leaders():
    """The 20 leader signals of a FollowingDriving run: 0.2..0.6 m, alternating sides."""
    return [raised_cosine_offset(m) * (1 if j % 2 == 0 else -1)
            for _ in range(4) for j, m in enumerate((0.2, 0.3, 0.4, 0.5, 0.6))]


def test_a_centred_straight_trajectory_is_affected_in_no_case():
    """Mean-aligned, a centred ego is the reference line itself: H_e = H_ref up to rounding."""
    for leader in scenario_leaders():
        ego = np.zeros_like(leader)
        result = case_similarity(ego, leader, SPEED, sample_time_s=TS)
        assert abs(result.h_ego_leader_m - result.h_reference_leader_m) < 1e-12  # the tie
        assert not result.affected
        farther = case_similarity(ego, leader, SPEED, sample_time_s=TS,
                                  test=AffectedTest(direction="farther"))
        assert not farther.affected


def test_the_tolerance_separates_a_tiny_copy_from_a_small_one():
    leader = raised_cosine_offset(0.5)
    h_ref = case_similarity(np.zeros_like(leader), leader, SPEED, sample_time_s=TS).h_reference_leader_m
    # An aligned copy scaled by alpha beats the reference by alpha * H_ref.
    for alpha, affected in ((0.5 * TIE_TOLERANCE_M / h_ref, False), (2.0 * TIE_TOLERANCE_M / h_ref, True)):
        result = case_similarity(delayed(leader, 0.6, gain=alpha), leader, SPEED, sample_time_s=TS)
        assert result.affected is affected
    strict = AffectedTest(tie_tolerance_m=0.0)
    tiny = delayed(leader, 0.6, gain=0.5 * TIE_TOLERANCE_M / h_ref)
    assert case_similarity(tiny, leader, SPEED, sample_time_s=TS, test=strict).affected


def test_the_paper_literal_verdict_uses_raw_offsets_without_lag():
    leader = raised_cosine_offset(0.5)
    centred = case_similarity(np.zeros_like(leader), leader, SPEED, sample_time_s=TS)
    # Raw: the centre line is max|y_l| = 0.5 m from the leader, farther than the mean line.
    assert centred.h_ego_leader_raw_m == pytest.approx(0.5, abs=1e-3)
    assert centred.paper_affected
    copy = case_similarity(leader.copy(), leader, SPEED, sample_time_s=TS)
    assert copy.h_ego_leader_raw_m == 0.0 and not copy.paper_affected and copy.affected
    ego = delayed(leader, 0.9) - 0.3
    biased = case_similarity(ego, leader, SPEED, sample_time_s=TS)
    # The 10 Hz point sets of the raw offsets (every 5th sample at 50 Hz).
    raw = hausdorff_distance(trajectory_points(ego[::5], SPEED, 5 * TS),
                             trajectory_points(leader[::5], SPEED, 5 * TS))
    assert biased.h_ego_leader_raw_m == pytest.approx(raw, abs=1e-12)
    assert biased.paper_affected and biased.affected  # far in raw terms, a copy when aligned


def test_cross_case_verdicts_pair_every_ego_case_with_every_leader():
    rng = np.random.default_rng(3)
    leaders = scenario_leaders()[:5]
    egos = [delayed(lead, 0.8, gain=0.8) + ou_noise(lead.size, 0.03, 4.0, rng) for lead in leaders]
    egos[2] = egos[2][:-40]  # a shorter case: pairs are trimmed to the shorter window
    leaders[2] = leaders[2][:-40]
    speeds = [25.0, 26.0, 27.0, 28.0, 29.0]
    matrix = cross_case_verdicts(egos, leaders, speeds, sample_time_s=TS)
    assert matrix.shape == (5, 5) and matrix.dtype == bool
    for i, j in np.ndindex(5, 5):
        m = min(egos[i].size, leaders[j].size)
        expected = case_similarity(egos[i][:m], leaders[j][:m], speeds[i], sample_time_s=TS).affected
        assert matrix[i, j] == expected
    assert matrix.diagonal().all()
    # Copies of a leftward offset do not match a rightward leader.
    assert not matrix[0, 1] and not matrix[1, 0]


def test_cross_case_verdicts_reject_unequal_lists():
    with pytest.raises(DataFormatError, match="got 2 ego cases, 1 leader cases and 2 speeds"):
        cross_case_verdicts([np.zeros(5)] * 2, [np.zeros(5)], [1.0, 1.0], sample_time_s=TS)


@pytest.mark.parametrize("speeds, sample_time_s, error, message", [
    ([-1.0], TS, DataFormatError, "mean_speed_mps = -1.0 is out of range [0, inf) m/s"),
    ([float("nan")], TS, DataFormatError, "mean_speed_mps = nan must be finite"),
    ([25.0], 0.0, ConfigError, "sample_time_s = 0.0 is out of range (0, inf) s"),
    ([25.0], -0.02, ConfigError, "sample_time_s = -0.02 is out of range (0, inf) s"),
])
def test_cross_case_verdicts_reject_bad_speeds_and_sample_times(speeds, sample_time_s, error, message):
    with pytest.raises(HwpError) as caught:
        cross_case_verdicts([np.zeros(5)], [np.zeros(5)], speeds, sample_time_s=sample_time_s)
    assert type(caught.value) is error and str(caught.value) == message


def test_the_smallest_valid_inputs_are_accepted():
    # Two samples make a case; a speed below 1 m/s and a tiny sample time are valid.
    assert cross_case_verdicts([[0.0, 0.1]], [[0.0, 0.1]], [0.5], sample_time_s=1e-3).shape == (1, 1)
    assert case_similarity([0.0, 0.1], [0.0, 0.1], 25.0, sample_time_s=TS).affected
    with pytest.raises(DataFormatError, match="^a case needs at least 2 samples, got 1$"):
        case_similarity([0.0], [0.0], 25.0, sample_time_s=TS)
    with pytest.raises(DataFormatError, match="^ego or leader offsets contain NaN or inf values$"):
        case_similarity([0.0, np.inf], [0.0, 0.1], 25.0, sample_time_s=TS)
