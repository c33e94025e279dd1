"""alpha/tau fits: the paper's grid search (exact against brute force) and the pooled fit."""

from __future__ import annotations

import dataclasses
import itertools
import math
import re

import numpy as np
import pytest
from scipy.signal import cont2discrete, lfilter
from synthetic_trajectories import ou_noise, raised_cosine_offset

from controllers.lateral import delay_samples, lateral_reference_trajectory
from hwp_env.errors import ConfigError, DataFormatError
from personalization.lateral_fit import (
    PAPER_ALPHA_GRID,
    PAPER_TAU_GRID_S,
    LateralCase,
    _increment_sums,
    fine_tau_grid_s,
    fit_cases_grid,
    fit_paper,
    fit_pooled,
    grid_squared_errors,
)
from personalization.similarity import AffectedTest, case_similarity

TS = 0.02
BOUND = 0.625
MAGNITUDES = (0.2, 0.3, 0.4, 0.5, 0.6)


def driver_cases(alpha, tau_s, wander_sd_m, rng, start_m=0.0, bound_m=BOUND, ts=TS):
    """20 cases: the scenario's offsets, alternating sides; ego = Eq. 5 + OU wander."""
    cases = []
    for j in range(20):
        leader = raised_cosine_offset(MAGNITUDES[j % 5], ts=ts) * (1 if j % 2 == 0 else -1)
        ego = lateral_reference_trajectory(
            leader, alpha, tau_s, sample_time_s=ts, initial_offset_m=start_m, bound_m=bound_m
        )
        if wander_sd_m:
            ego = ego + ou_noise(leader.size, wander_sd_m, 4.0, rng, ts=ts)
        cases.append(LateralCase(ego, leader, label=f"case {j}"))
    return cases


def brute_force_sse(case, alphas, taus, bound_m, ts=TS):
    """Eq. 5 evaluated at every grid point separately."""
    sse = np.empty((alphas.size, taus.size))
    for (i, a), (j, t) in itertools.product(enumerate(alphas), enumerate(taus)):
        prediction = lateral_reference_trajectory(
            case.leader_offset_m, a, t, sample_time_s=ts,
            initial_offset_m=float(case.ego_offset_m[0]), bound_m=bound_m,
        )
        sse[i, j] = np.sum((case.ego_offset_m - prediction) ** 2)
    return sse


def eq5_rmse(cases, alpha, tau_s, ts, bound_m):
    """RMS error of Eq. 5 with one (alpha, tau) over all samples of the cases."""
    errors = np.concatenate([
        case.ego_offset_m - lateral_reference_trajectory(
            case.leader_offset_m, alpha, tau_s, sample_time_s=ts,
            initial_offset_m=float(case.ego_offset_m[0]), bound_m=bound_m,
        )
        for case in cases
    ])
    return float(np.sqrt(np.mean(errors**2)))


def brute_force_pooled(cases, taus, ts, increment_s, bound_m, alpha_range):
    """The pooled fit from its definition: per tau the m-sample increments of Eq. 5 (alpha
    1, from lateral_reference_trajectory), the limited least-squares alpha, and the error
    summed sample by sample over the kept increments; the least error wins."""
    step = max(1, round(increment_s / ts))
    num, den, parts = np.zeros(taus.size), np.zeros(taus.size), []
    for case in cases:
        y = case.ego_offset_m
        lagged = lateral_reference_trajectory(case.leader_offset_m, np.ones_like(taus), taus, sample_time_s=ts)
        r, g = y[step:] - y[:-step], lagged[:, step:] - lagged[:, :-step]
        w = np.ones_like(r)
        if bound_m is not None:
            w = ((np.abs(y[step:]) < bound_m) & (np.abs(y[:-step]) < bound_m)).astype(float)
        num, den = num + g @ (w * r), den + (g * g) @ w
        parts.append((r, g, w))
    alpha = np.clip(np.divide(num, den, out=np.zeros_like(num), where=den > 0), *alpha_range)
    sse = sum(np.sum(w * (r - alpha[:, None] * g) ** 2, axis=1) for r, g, w in parts)
    i = int(np.argmin(sse))
    return float(alpha[i]), float(taus[i]) if alpha[i] != 0 else 0.0


def whole(message):
    """A ``pytest.raises`` pattern for exactly this message."""
    return f"^{re.escape(message)}$"


@pytest.mark.parametrize("bound_m", [None, BOUND])
@pytest.mark.parametrize("seed", range(3))
def test_grid_errors_equal_brute_force_at_every_grid_point(seed, bound_m):
    rng = np.random.default_rng(seed)
    # Start near the bound so that clipping is active on part of the grid.
    case = driver_cases(0.8, 1.1, 0.05, rng, start_m=0.3)[4 + 10 * (seed % 2)]
    fast = grid_squared_errors(case, sample_time_s=TS, bound_m=bound_m)
    slow = brute_force_sse(case, PAPER_ALPHA_GRID, PAPER_TAU_GRID_S, bound_m)
    np.testing.assert_allclose(fast, slow, rtol=1e-9, atol=1e-12)
    if bound_m is not None:
        unclipped = grid_squared_errors(case, sample_time_s=TS)
        assert not np.allclose(unclipped, fast)  # the clip matters in this case


@pytest.mark.parametrize("start_m", [-0.7, -0.5, 0.0, 0.5, 0.7])
@pytest.mark.parametrize("seed", range(2))
def test_grid_errors_equal_brute_force_on_short_wide_cases(seed, start_m):
    """Cases of 30 samples at Ts = 0.04 s (so delays of n - 1, n and more are on the grid),
    a leader that starts and ends off centre and moves beyond +-1 m, alphas of both signs
    and an ego starting anywhere, even beyond the bound: both clips and every delay."""
    rng = np.random.default_rng(seed)
    ts, n = 0.04, 30
    leader = rng.normal(0.0, 0.3) + np.cumsum(rng.normal(0.0, 0.3, n))
    case = LateralCase(start_m + rng.normal(0.0, 0.2, n) * (np.arange(n) > 0), leader)
    alphas, taus = np.linspace(-1.0, 1.0, 41), np.r_[0.0, fine_tau_grid_s(ts)]
    assert np.ptp(leader) > 1.0 and delay_samples(taus, ts).max() > n
    for bound_m in (None, BOUND):
        fast = grid_squared_errors(case, sample_time_s=ts, bound_m=bound_m, alpha_grid=alphas, tau_grid_s=taus)
        slow = brute_force_sse(case, alphas, taus, bound_m, ts=ts)
        np.testing.assert_allclose(fast, slow, rtol=1e-9, atol=1e-12)


def test_grid_accepts_the_ends_of_the_parameter_ranges():
    case = driver_cases(0.5, 1.0, 0.0, None)[0]
    sse = grid_squared_errors(case, alpha_grid=[-1.0, 1.0], tau_grid_s=[0.0, 2.0])
    np.testing.assert_allclose(sse, brute_force_sse(case, np.array([-1.0, 1.0]), np.array([0.0, 2.0]), None))


@pytest.mark.parametrize(
    "fit",
    [
        lambda cases, **kw: (grid_squared_errors(cases[0], **kw),),
        lambda cases, **kw: dataclasses.astuple(fit_cases_grid(cases, **kw)),
        lambda cases, **kw: dataclasses.astuple(fit_paper(cases, [True, True], **kw)),
        lambda cases, **kw: dataclasses.astuple(fit_pooled(cases, **kw)),
    ],
)
def test_the_default_sample_time_is_20_ms(fit):
    cases = driver_cases(0.6, 1.0, 0.02, np.random.default_rng(3))[:2]
    np.testing.assert_equal(fit(cases), fit(cases, sample_time_s=0.02))
    with pytest.raises(AssertionError):  # the sample time matters
        np.testing.assert_equal(fit(cases), fit(cases, sample_time_s=0.04))


def test_grid_search_picks_the_brute_force_optimum():
    rng = np.random.default_rng(7)
    cases = driver_cases(0.7, 0.9, 0.1, rng, start_m=0.1)
    fit = fit_cases_grid(cases, sample_time_s=TS, bound_m=BOUND)
    for k, case in enumerate(cases):
        slow = brute_force_sse(case, PAPER_ALPHA_GRID, PAPER_TAU_GRID_S, BOUND)
        i, j = np.unravel_index(np.argmin(slow), slow.shape)
        assert (fit.alpha[k], fit.tau_s[k]) == (PAPER_ALPHA_GRID[i], PAPER_TAU_GRID_S[j])
        assert fit.sse_m2[k] == pytest.approx(slow[i, j], rel=1e-9, abs=1e-12)
        assert fit.rmse_m[k] == pytest.approx(np.sqrt(slow[i, j] / case.n_samples))


@pytest.mark.parametrize(("alpha", "tau_s"), [(0.35, 0.65), (0.9, 1.05), (1.0, 2.0), (0.05, 0.05)])
def test_grid_search_recovers_noise_free_grid_parameters(alpha, tau_s):
    cases = driver_cases(alpha, tau_s, 0.0, None, start_m=0.05)
    fit = fit_cases_grid(cases, sample_time_s=TS, bound_m=BOUND)
    np.testing.assert_allclose(fit.alpha, alpha)
    np.testing.assert_allclose(fit.tau_s, tau_s)
    np.testing.assert_allclose(fit.sse_m2, 0.0, atol=1e-12)


def test_a_motionless_ego_gets_alpha_zero_and_the_smallest_tau():
    leader = raised_cosine_offset(0.4)
    fit = fit_cases_grid([LateralCase(np.zeros_like(leader), leader)], sample_time_s=TS)
    assert (fit.alpha[0], fit.tau_s[0]) == (0.0, 0.05)


def test_paper_method_averages_the_affected_cases():
    cases = driver_cases(0.6, 1.0, 0.0, None)[:2] + driver_cases(0.4, 0.5, 0.0, None)[:2]
    fit = fit_paper(cases, [True, True, True, False], sample_time_s=TS, bound_m=BOUND)
    assert fit.method == "paper" and fit.n_cases == 3
    assert fit.alpha == pytest.approx((0.6 + 0.6 + 0.4) / 3)
    assert fit.tau_s == pytest.approx((1.0 + 1.0 + 0.5) / 3)
    assert fit.rmse_m > 0.0


def test_paper_method_without_affected_cases_gives_zero():
    cases = driver_cases(0.6, 1.0, 0.0, None)[:3]
    fit = fit_paper(cases, [False] * 3, sample_time_s=TS)
    assert (fit.alpha, fit.tau_s, fit.n_cases) == (0.0, 0.0, 0)
    assert fit.method == "paper"
    assert np.isnan(fit.rmse_m)


def test_paper_fit_is_the_mean_grid_optimum_of_the_affected_cases():
    """Two drivers' cases at Ts = 0.04 s with the clip active; flags given as 0/1."""
    ts, rng = 0.04, np.random.default_rng(11)
    cases = (driver_cases(0.95, 1.2, 0.03, rng, start_m=0.3, ts=ts)[2:5]
             + driver_cases(0.5, 0.6, 0.03, rng, start_m=0.3, ts=ts)[2:5])
    affected = [0, 0, 1, 1, 1, 0]
    grid = fit_cases_grid(cases, sample_time_s=ts, bound_m=BOUND)
    assert not np.array_equal(grid.alpha, fit_cases_grid(cases, sample_time_s=ts).alpha)  # the clip matters
    fit = fit_paper(cases, affected, sample_time_s=ts, bound_m=BOUND)
    assert fit == fit_paper(cases, affected, sample_time_s=ts, bound_m=BOUND, grid_fit=grid)
    assert (fit.method, fit.n_cases) == ("paper", 3)
    chosen = [2, 3, 4]
    assert fit.alpha == pytest.approx(np.mean(grid.alpha[chosen]), abs=1e-12)
    assert fit.tau_s == pytest.approx(np.mean(grid.tau_s[chosen]), abs=1e-12)
    rmse = eq5_rmse([cases[k] for k in chosen], fit.alpha, fit.tau_s, ts, BOUND)
    assert fit.rmse_m == pytest.approx(rmse, rel=1e-12)
    assert rmse != pytest.approx(eq5_rmse([cases[k] for k in chosen], fit.alpha, fit.tau_s, ts, None))


def test_fine_tau_grid_is_every_sample_delay():
    grid = fine_tau_grid_s(TS)
    assert grid.size == 100
    assert grid[0] == pytest.approx(TS) and grid[-1] == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("sample_time_s", "expected"), [(2.0, [2.0]), (0.9, [0.9, 1.8]), (0.5, [0.5, 1.0, 1.5, 2.0])]
)
def test_fine_tau_grid_down_to_a_single_delay(sample_time_s, expected):
    np.testing.assert_allclose(fine_tau_grid_s(sample_time_s), expected)


@pytest.mark.parametrize(("alpha", "tau_s"), [(0.37, 0.68), (0.913, 1.03), (0.5, 1.99)])
def test_pooled_fit_recovers_noise_free_parameters_off_the_paper_grid(alpha, tau_s):
    cases = driver_cases(alpha, tau_s, 0.0, None)
    fit = fit_pooled(cases, sample_time_s=TS, bound_m=BOUND)
    assert fit.method == "pooled" and fit.n_cases == 20
    assert fit.alpha == pytest.approx(alpha, abs=1e-9)
    assert fit.tau_s == pytest.approx(delay_samples(tau_s, TS) * TS, abs=1e-9)
    assert fit.rmse_m == pytest.approx(0.0, abs=1e-6)


def test_pooled_fit_accounts_for_the_safe_boundary_clip():
    # Starting 0.3 m left, the 0.5 and 0.6 m left offsets with alpha 0.95 hit the bound.
    cases = driver_cases(0.95, 1.2, 0.0, None, start_m=0.3)
    clipped = fit_pooled(cases, sample_time_s=TS, bound_m=BOUND)
    assert clipped.alpha == pytest.approx(0.95, abs=1e-9)
    assert clipped.tau_s == pytest.approx(1.2, abs=1e-9)
    assert clipped.rmse_m == pytest.approx(0.0, abs=1e-9)  # Eq. 5 with its clip is exact
    naive = fit_pooled(cases, sample_time_s=TS)  # ignores the clip: biased
    assert abs(naive.alpha - 0.95) > 0.01


def test_pooled_fit_of_an_unresponsive_driver_is_zero():
    leader = raised_cosine_offset(0.5)
    ego = -0.2 * (leader - leader[0])  # moves away: least squares wants alpha < 0
    fit = fit_pooled([LateralCase(ego, leader)], sample_time_s=TS)
    assert (fit.alpha, fit.tau_s) == (0.0, 0.0)
    assert fit_pooled([], sample_time_s=TS).n_cases == 0
    empty = fit_pooled([], sample_time_s=TS)
    assert (empty.alpha, empty.tau_s, empty.method, empty.n_cases) == (0.0, 0.0, "pooled", 0)
    assert math.isnan(empty.rmse_m)


@pytest.mark.filterwarnings("error")
def test_pooled_fit_without_leader_motion_is_zero_and_warns_nothing():
    ego = raised_cosine_offset(0.3) + 0.1
    fit = fit_pooled([LateralCase(ego, np.full(ego.size, -0.4))], sample_time_s=TS)
    assert (fit.alpha, fit.tau_s, fit.method, fit.n_cases) == (0.0, 0.0, "pooled", 1)
    assert fit.rmse_m == pytest.approx(np.sqrt(np.mean((ego - ego[0]) ** 2)), rel=1e-12)


@pytest.mark.parametrize(("alpha", "alpha_range", "expected"), [
    (0.8, (0.0, 0.6), 0.6),
    (0.3, (0.5, 1.0), 0.5),
    (-0.2, (-1.0, 1.0), -0.2),  # a driver moving away, when the range allows it
    (-0.7, (-0.5, 0.0), -0.5),
])
def test_pooled_alpha_is_limited_to_alpha_range(alpha, alpha_range, expected):
    cases = driver_cases(alpha, 0.7, 0.0, None)[:4]
    fit = fit_pooled(cases, sample_time_s=TS, alpha_range=alpha_range)
    assert fit.alpha == pytest.approx(expected, abs=1e-12)
    assert fit.tau_s == pytest.approx(0.7, abs=1e-12)


def test_pooled_fit_compares_the_delays_at_their_limited_alpha():
    """A leader step of 0.1 m answered fully 20 samples later (alpha 1, limited to 0.5)
    and one of 0.2 m answered by 0.093 m at once (alpha 0.372). At its limited alpha the
    late answer's error is s_rr - 0.0075 m^2 and beats the immediate one's s_rr - 0.0069
    m^2; the error off the least-squares alpha is where a wrong quadratic form would show
    (it would pick tau = 0)."""
    k = np.arange(40)
    leader, ego = 0.1 * (k >= 5) + 0.2 * (k >= 30), 0.1 * (k >= 25) + 0.093 * (k >= 30)
    fit = fit_pooled([LateralCase(ego, leader)], sample_time_s=0.04, tau_grid_s=[0.0, 0.8],
                     alpha_range=(0.0, 0.5), increment_s=0.04)
    assert (fit.alpha, fit.tau_s) == (0.5, pytest.approx(0.8, abs=1e-12))


@pytest.mark.parametrize(
    ("ts", "increment_s", "bound_m", "tau_grid_s", "alpha_range"),
    [
        (0.02, 0.5, BOUND, None, (0.0, 1.0)),
        (0.02, 0.02, None, None, (0.0, 1.0)),
        (0.02, 0.01, BOUND, None, (0.0, 1.0)),  # less than a sample: one sample
        (0.04, 0.2, BOUND, [0.4, 0.6, 1.6], (-0.5, 0.7)),
        (0.04, 1.0, None, [0.0, 0.52, 2.0], (0.0, 1.0)),
    ],
)
def test_pooled_fit_equals_its_definition_on_noisy_cases(ts, increment_s, bound_m, tau_grid_s, alpha_range):
    rng = np.random.default_rng(int(increment_s * 100))
    cases = driver_cases(0.8, 1.1, 0.05, rng, start_m=0.3, ts=ts)[:6]
    fit = fit_pooled(cases, sample_time_s=ts, bound_m=bound_m, tau_grid_s=tau_grid_s,
                     alpha_range=alpha_range, increment_s=increment_s)
    taus = fine_tau_grid_s(ts) if tau_grid_s is None else np.array(tau_grid_s)
    alpha, tau = brute_force_pooled(cases, taus, ts, increment_s, bound_m, alpha_range)
    assert fit.alpha == pytest.approx(alpha, abs=1e-9) and fit.tau_s == tau
    assert fit.rmse_m == pytest.approx(eq5_rmse(cases, fit.alpha, fit.tau_s, ts, bound_m), rel=1e-12)


@pytest.mark.parametrize("bound", [math.inf, 0.6])
@pytest.mark.parametrize("step", [1, 3, 9, 10, 12])
def test_increment_sums_match_their_definition(step, bound):
    """``_increment_sums`` against its docstring, sample by sample, for delays up to n + 2."""
    rng = np.random.default_rng(step)
    n = 10
    ego, leader = rng.normal(0.0, 0.5, n), 0.3 + np.cumsum(rng.normal(0.0, 0.3, n))
    delays = np.arange(n + 3)
    s_rr, s_rg, s_gg = _increment_sums(LateralCase(ego, leader), delays, step, bound)
    lp = leader - leader[0]

    def g(j):
        return 0.0 if j < 0 else lp[j] - lp[max(j - step, 0)]

    kept = [(ego[k] - ego[k - step], k) for k in range(step, n)
            if abs(ego[k]) < bound and abs(ego[k - step]) < bound]
    assert s_rr == pytest.approx(sum(r * r for r, _ in kept), abs=1e-12)
    np.testing.assert_allclose(s_rg, [sum(r * g(k - d) for r, k in kept) for d in delays], atol=1e-12)
    np.testing.assert_allclose(s_gg, [sum(g(k - d) ** 2 for _, k in kept) for d in delays], atol=1e-12)


def test_pooled_fit_removes_the_selection_bias_of_weak_responders():
    """The paper's method fits only cases that passed the (paper's raw) test: alpha comes out high."""
    alpha, tau = 0.55, 0.95
    paper, pooled = [], []
    for seed in range(6):
        cases = driver_cases(alpha, tau, 0.12, np.random.default_rng(seed))
        affected = [
            case_similarity(c.ego_offset_m, c.leader_offset_m, 25.0, sample_time_s=TS,
                            test=AffectedTest(align="none")).affected
            for c in cases
        ]
        paper.append(fit_paper(cases, affected, sample_time_s=TS, bound_m=BOUND).alpha)
        pooled.append(fit_pooled(cases, sample_time_s=TS, bound_m=BOUND).alpha)
    assert np.mean(paper) > alpha + 0.08
    assert abs(np.mean(pooled) - alpha) < 0.07
    assert abs(np.mean(pooled) - alpha) < abs(np.mean(paper) - alpha)


def test_lateral_case_rejects_bad_data():
    with pytest.raises(DataFormatError, match="driver 3, case 7: ego or leader offsets contain NaN"):
        LateralCase(np.r_[0.0, np.nan], np.zeros(2), label="driver 3, case 7")
    with pytest.raises(DataFormatError, match=r"case: needs at least 2 samples, got 1"):
        LateralCase(np.zeros(1), np.zeros(1))
    with pytest.raises(DataFormatError, match=r"got shapes \(3,\) and \(4,\)"):
        LateralCase(np.zeros(3), np.zeros(4))
    with pytest.raises(DataFormatError, match=whole(
        "x: ego and leader offsets must be 1-D arrays of equal length, got shapes (2, 2) and (2, 2)"
    )):
        LateralCase(np.zeros((2, 2)), np.zeros((2, 2)), label="x")


def test_lateral_case_keeps_read_only_float_copies():
    ego, leader = [0, 1, 2], np.array([0, 0, 1])
    case = LateralCase(ego, leader)
    leader[0] = 5
    for stored, given in ((case.ego_offset_m, [0, 1, 2]), (case.leader_offset_m, [0, 0, 1])):
        assert isinstance(stored, np.ndarray) and stored.dtype == np.float64
        np.testing.assert_array_equal(stored, given)
        with pytest.raises(ValueError, match="read-only"):
            stored[0] = 1.0
    assert case.n_samples == 3


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda c: fit_cases_grid(c, sample_time_s=-0.02), r"sample_time_s = -0.02 is out of range \(0, inf\) s"),
        (lambda c: fit_cases_grid(c, bound_m=0.0), r"bound_m = 0.0 is out of range \(0, inf\) m"),
        (lambda c: fit_cases_grid(c, alpha_grid=[0.5, 1.5]), "alpha_grid value 1.5 is out of range"),
        (lambda c: fit_cases_grid(c, tau_grid_s=[]), "tau_grid_s must be a non-empty 1-D array"),
        (lambda c: fit_cases_grid([np.zeros(3)]), "expected LateralCase objects, got ndarray"),
        (lambda c: fit_paper(c, [True]), r"affected has shape \(1,\), expected \(2,\)"),
        (lambda c: fit_pooled(c, alpha_range=(0.5, 0.2)), r"alpha_range\[1\] = 0.2 is out of range \[0.5, 1\]"),
        (lambda c: fit_pooled(c, increment_s=0.0), r"increment_s = 0.0 is out of range \(0, inf\) s"),
        (lambda c: fine_tau_grid_s(3.0), r"leaves no delay in \(0, 2.0\] s"),
        (lambda c: grid_squared_errors(c[0], alpha_grid=[0.5, 1.5]),
         whole("alpha_grid value 1.5 is out of range [-1.0, 1.0]")),
        (lambda c: grid_squared_errors(c[0], tau_grid_s=[0.5, -0.1]),
         whole("tau_grid_s value -0.1 is out of range [0.0, 2.0] s")),
        (lambda c: fit_cases_grid(c, alpha_grid=[-1.0000001]),
         whole("alpha_grid value -1.0000001 is out of range [-1.0, 1.0]")),
        (lambda c: fit_cases_grid(c, alpha_grid=[0.5, np.nan]),
         whole("alpha_grid value nan is out of range [-1.0, 1.0]")),
        (lambda c: fit_cases_grid(c, tau_grid_s=[2.0000001]),
         whole("tau_grid_s value 2.0000001 is out of range [0.0, 2.0] s")),
        (lambda c: fit_cases_grid(c, tau_grid_s=[1, 3]),  # read as floats
         whole("tau_grid_s value 3.0 is out of range [0.0, 2.0] s")),
        (lambda c: fit_cases_grid(c, tau_grid_s=np.zeros((2, 2))),
         whole("tau_grid_s must be a non-empty 1-D array, got shape (2, 2)")),
        (lambda c: fit_pooled(c, tau_grid_s=[2.5]), whole("tau_grid_s value 2.5 is out of range [0.0, 2.0] s")),
        (lambda c: fit_pooled(c, alpha_range=(-1.5, 1.0)), whole("alpha_range[0] = -1.5 is out of range [-1, 1]")),
        (lambda c: fit_pooled(c, alpha_range=(1.5, 1.0)), whole("alpha_range[0] = 1.5 is out of range [-1, 1]")),
        (lambda c: fit_pooled(c, alpha_range=(0.0, 1.5)), whole("alpha_range[1] = 1.5 is out of range [0, 1]")),
        (lambda c: fit_paper(c, [True, True], grid_fit=fit_cases_grid(c + c[:1])),
         whole("grid_fit covers 3 cases, expected 2")),
        (lambda c: fine_tau_grid_s(0.0), whole("sample_time_s = 0.0 is out of range (0, inf) s")),
        (lambda c: fine_tau_grid_s(2.0000001), whole("sample_time_s = 2.0000001 s leaves no delay in (0, 2.0] s")),
    ],
)
def test_fits_reject_bad_parameters(call, match):
    cases = driver_cases(0.5, 1.0, 0.0, None)[:2]
    with pytest.raises(ConfigError, match=match):
        call(cases)


# ------------------------------------------------------- recovery on human-like responses


def tracked(signal, ts=TS, omega=2.0):
    """A critically damped second-order low-pass (a human's lane-keeping loop, ~1 s lag)."""
    num, den, _ = cont2discrete(([omega**2], [1.0, 2.0 * omega, omega**2]), ts, method="zoh")
    return lfilter(np.ravel(num), den, signal)


def human_like_cases(alpha, tau_s, rng, *, bias_m, wander_sd_m=0.14, gain_cv=0.15, delay_sd_s=0.1):
    """20 cases of one drive: lane bias + tracked OU wander (4.5 s), continuous over the
    drive, plus Eq. 5 with a gain and a delay drawn per case around (alpha, tau)."""
    n = raised_cosine_offset(0.2).size
    wander = tracked(ou_noise(20 * n + 500, wander_sd_m, 4.5, rng))[500:]
    cases = []
    for j in range(20):
        leader = raised_cosine_offset(MAGNITUDES[j % 5]) * (1 if j % 2 == 0 else -1)
        a = float(np.clip(alpha * (1 + gain_cv * rng.normal()), 0, 1))
        t = float(np.clip(tau_s + delay_sd_s * rng.normal(), 0, 2))
        ego = bias_m + wander[j * n:(j + 1) * n] + lateral_reference_trajectory(leader, a, t)
        cases.append(LateralCase(ego, leader, label=f"case {j}"))
    return cases


def test_pooled_fit_recovers_a_human_like_population():
    """Lane bias, a slow wander (SD 0.14 m) and trial-to-trial variation, as in
    docs/human-driver-model.md: mean errors well inside alpha 0.05 and tau 0.1 s, and
    smaller than the paper's per-case grid means over all cases."""
    rng = np.random.default_rng(2024)
    errors, paper_errors = [], []
    for _ in range(12):
        alpha, tau = rng.uniform(0.3, 1.0), rng.uniform(0.5, 1.5)
        cases = human_like_cases(alpha, tau, rng, bias_m=rng.normal(0, 0.1))
        fit = fit_pooled(cases, sample_time_s=TS, bound_m=BOUND)
        errors.append((abs(fit.alpha - alpha), abs(fit.tau_s - tau)))
        paper = fit_paper(cases, [True] * 20, sample_time_s=TS, bound_m=BOUND)
        paper_errors.append((abs(paper.alpha - alpha), abs(paper.tau_s - tau)))
    alpha_mae, tau_mae = np.mean(errors, axis=0)
    assert alpha_mae < 0.045 and tau_mae < 0.06  # the level fit of the offsets: 0.075, 0.089 s
    assert alpha_mae < np.mean(paper_errors, axis=0)[0]


def test_per_case_offsets_cancel_in_the_increments():
    """The ego's level at a case start (lane bias plus the wander of the moment) is a
    constant per case: it does not change the increments, so the fit is exact."""
    rng = np.random.default_rng(5)
    clean = driver_cases(0.62, 0.84, 0.0, None)
    shifted = [LateralCase(c.ego_offset_m + rng.normal(0, 0.15), c.leader_offset_m) for c in clean]
    fit = fit_pooled(shifted, sample_time_s=TS)
    assert fit.alpha == pytest.approx(0.62, abs=1e-9)
    assert fit.tau_s == pytest.approx(0.84, abs=1e-9)


@pytest.mark.parametrize("increment_s", [0.02, 0.1, 0.5])
def test_every_increment_step_is_exact_without_noise(increment_s):
    cases = driver_cases(0.45, 1.37, 0.0, None)
    fit = fit_pooled(cases, sample_time_s=TS, increment_s=increment_s)
    assert fit.alpha == pytest.approx(0.45, abs=1e-9)
    assert fit.tau_s == pytest.approx(delay_samples(1.37, TS) * TS, abs=1e-9)


def test_a_lane_bias_does_not_change_the_fit():
    """The same driver with and without a lane bias gets the same fit (no sample is left
    out without a bound, so the increments are identical)."""
    rng_a, rng_b = np.random.default_rng(8), np.random.default_rng(8)
    left = fit_pooled(human_like_cases(0.7, 1.1, rng_a, bias_m=0.2), sample_time_s=TS)
    right = fit_pooled(human_like_cases(0.7, 1.1, rng_b, bias_m=-0.2), sample_time_s=TS)
    assert (left.alpha, left.tau_s) == (pytest.approx(right.alpha, abs=1e-12), right.tau_s)
