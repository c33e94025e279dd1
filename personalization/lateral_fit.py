"""Fitting the lateral sensitivity alpha and response delay tau (paper section 3.3.2).

The model is Eq. 5 as implemented by
:func:`controllers.lateral.lateral_reference_trajectory`, driven by the observed leader
offsets of a case and started from the ego's observed offset at the start of the case:

    yhat(k) = clip(y(0) + alpha * L_d(k), -b, b),   L_d(k) = l[max(k - d, 0)] - l[0],

``d = round(tau / Ts)`` and ``b`` the safe bound (``None``: no clipping). ``L_d`` is
``lateral_reference_trajectory(l, 1, tau)`` (the project's single Eq. 5 implementation);
both fits use that the model is linear in alpha before the clip.

**Paper method** (:func:`fit_cases_grid`, :func:`fit_paper`): for each case the grid point
``alpha in {0, 0.05, ..., 1}``, ``tau in {0.05, 0.10, ..., 2.0} s`` with the least squared
error ``sum_k (y(k) - yhat(k))^2``; the driver's alpha and tau are the means over the
affected cases. The search is exact on the grid and vectorised: without clipping the
error is the quadratic ``S_rr - 2 alpha S_rL(d) + alpha^2 S_LL(d)`` of three sums per
delay, and the grid points whose prediction reaches the bound (found exactly from
``max_k L_d`` and ``min_k L_d``) are evaluated sample by sample with the clip. Ties go to
the smaller alpha, then the smaller tau (with alpha = 0 every tau ties: tau is the
smallest grid value).

**Pooled method** (:func:`fit_pooled`, the default of the pipeline): alpha and tau fitted
jointly over all cases of a driver. For each delay on a fine grid (every whole sample in
``(0, 2] s``) alpha is the least-squares value over all samples, limited to [0, 1] (the
error is a 1-D quadratic, so the limit is exact); the delay with the least total error
wins. Safe-boundary clipping: a clipped sample's prediction does not depend on alpha,
so the alpha that is stationary for the clipped error is the least-squares alpha over
the samples left unclipped at that alpha. It is found by fixed-point iteration from the
unclipped solution (the iterate with the least clipped error is kept), and the delays
are compared by their clipped error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from controllers.lateral import delay_samples, lateral_reference_trajectory
from hwp_env.errors import ConfigError, DataFormatError

__all__ = [
    "PAPER_ALPHA_GRID",
    "PAPER_TAU_GRID_S",
    "CaseGridFit",
    "LateralCase",
    "LateralFit",
    "fine_tau_grid_s",
    "fit_cases_grid",
    "fit_paper",
    "fit_pooled",
    "grid_squared_errors",
]

#: The paper's alpha grid: 0 to 1 in steps of 0.05.
PAPER_ALPHA_GRID: np.ndarray = np.round(np.arange(21) * 0.05, 10)
#: The paper's tau grid [s]: 0.05 to 2.0 in steps of 0.05.
PAPER_TAU_GRID_S: np.ndarray = np.round(np.arange(1, 41) * 0.05, 10)

_MAX_TAU_S = 2.0


@dataclass(frozen=True, eq=False)
class LateralCase:
    """The lateral offsets of one case window, sampled every ``Ts``.

    Attributes:
        ego_offset_m: Ego lateral offset from its lane centre [m], shape (n,).
        leader_offset_m: Leader lateral offset from its lane centre [m], shape (n,).
        label: Name used in error messages (e.g. ``"driver 3, case 7"``).

    Raises:
        DataFormatError: The arrays are not 1-D, differ in length, have fewer than 2
            samples or contain NaN/inf (the message names ``label``).
    """

    ego_offset_m: np.ndarray
    leader_offset_m: np.ndarray
    label: str = "case"

    def __post_init__(self) -> None:
        ego = np.array(self.ego_offset_m, dtype=float)
        leader = np.array(self.leader_offset_m, dtype=float)
        if ego.ndim != 1 or leader.ndim != 1 or ego.shape != leader.shape:
            raise DataFormatError(
                f"{self.label}: ego and leader offsets must be 1-D arrays of equal length, "
                f"got shapes {ego.shape} and {leader.shape}"
            )
        if ego.shape[0] < 2:
            raise DataFormatError(f"{self.label}: needs at least 2 samples, got {ego.shape[0]}")
        if not (np.all(np.isfinite(ego)) and np.all(np.isfinite(leader))):
            raise DataFormatError(f"{self.label}: ego or leader offsets contain NaN or inf")
        ego.flags.writeable = False
        leader.flags.writeable = False
        object.__setattr__(self, "ego_offset_m", ego)
        object.__setattr__(self, "leader_offset_m", leader)

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.ego_offset_m.shape[0])


@dataclass(frozen=True, eq=False)
class CaseGridFit:
    """Per-case results of the paper's grid search.

    Attributes:
        alpha: Best alpha per case [-], shape (n_cases,).
        tau_s: Best tau per case [s].
        sse_m2: Squared error at the best grid point [m^2].
        rmse_m: Root mean squared error at the best grid point [m].
    """

    alpha: np.ndarray
    tau_s: np.ndarray
    sse_m2: np.ndarray
    rmse_m: np.ndarray


@dataclass(frozen=True)
class LateralFit:
    """A driver's fitted lateral parameters.

    Attributes:
        alpha: Sensitivity [-].
        tau_s: Response delay [s].
        method: ``"paper"`` or ``"pooled"``.
        n_cases: Cases the fit used (for ``paper``: the affected cases).
        rmse_m: Root mean squared error of Eq. 5 with (alpha, tau) over those cases [m];
            NaN when no case was used.
    """

    alpha: float
    tau_s: float
    method: str
    n_cases: int
    rmse_m: float


def _check_sample_time(sample_time_s: float) -> float:
    if not (isinstance(sample_time_s, (int, float)) and math.isfinite(sample_time_s)
            and sample_time_s > 0.0):
        raise ConfigError(f"sample_time_s = {sample_time_s!r} is out of range (0, inf) s")
    return float(sample_time_s)


def _check_bound(bound_m: float | None) -> float:
    if bound_m is None:
        return math.inf
    if not (isinstance(bound_m, (int, float)) and math.isfinite(bound_m) and bound_m > 0.0):
        raise ConfigError(f"bound_m = {bound_m!r} is out of range (0, inf) m")
    return float(bound_m)


def _check_grid(name: str, values: ArrayLike, low: float, high: float, unit: str) -> np.ndarray:
    grid = np.asarray(values, dtype=float)
    if grid.ndim != 1 or grid.size == 0:
        raise ConfigError(f"{name} must be a non-empty 1-D array, got shape {grid.shape}")
    bad = ~np.isfinite(grid) | (grid < low) | (grid > high)
    if bad.any():
        raise ConfigError(f"{name} value {grid[bad][0]} is out of range [{low}, {high}] {unit}")
    return grid


def _as_cases(cases: Sequence[LateralCase]) -> list[LateralCase]:
    cases = list(cases)
    for case in cases:
        if not isinstance(case, LateralCase):
            raise ConfigError(f"expected LateralCase objects, got {type(case).__name__}")
    return cases


def _lagged_leader(case: LateralCase, tau_s: np.ndarray, sample_time_s: float) -> np.ndarray:
    """``L_d(k)`` for every tau: Eq. 5 with alpha = 1, start 0 and no clip, shape (m, n)."""
    return lateral_reference_trajectory(
        case.leader_offset_m, np.ones_like(tau_s), tau_s, sample_time_s=sample_time_s
    )


@dataclass(frozen=True, eq=False)
class _DelayStats:
    """Per-delay sums of one case, for the rows ``L_d`` of :func:`_lagged_leader`.

    With ``l' = l - l[0]`` (so ``l'[0] = 0``) the row is ``L_d(k) = l'[max(k - d, 0)]``,
    hence, without building it: ``sum_k L_d(k)^2`` is a prefix sum of ``l'^2``,
    ``sum_k r(k) L_d(k)`` the cross-correlation of ``r`` and ``l'`` at lag d, and
    ``max_k L_d(k)`` / ``min_k L_d(k)`` running extremes of ``l'``. The tests check these
    against :func:`controllers.lateral.lateral_reference_trajectory` at every grid point.
    """

    y0: float
    s_rr: float
    s_rl: np.ndarray
    s_ll: np.ndarray
    lag_max: np.ndarray
    lag_min: np.ndarray


def _delay_stats(case: LateralCase, delays: np.ndarray) -> _DelayStats:
    y = case.ego_offset_m
    leader = case.leader_offset_m - case.leader_offset_m[0]
    n = y.shape[0]
    y0 = float(y[0])
    r = y - y0
    clamped = np.minimum(delays, n - 1)
    last = n - 1 - clamped  # the last leader sample each row reaches
    inside = delays < n  # a delay of n or more leaves every row at l'[0] = 0
    # correlation[d] = sum_j r[j + d] l'[j], for the lags 0 .. max delay only.
    padded = np.concatenate((r, np.zeros(int(clamped.max()))))
    correlation = np.correlate(padded, leader, mode="valid")
    s_rl = np.where(inside, correlation[clamped], 0.0)
    s_ll = np.where(inside, np.cumsum(leader * leader)[last], 0.0)
    lag_max = np.where(inside, np.maximum.accumulate(leader)[last], 0.0)
    lag_min = np.where(inside, np.minimum.accumulate(leader)[last], 0.0)
    return _DelayStats(y0=y0, s_rr=float(r @ r), s_rl=s_rl, s_ll=s_ll,
                       lag_max=lag_max, lag_min=lag_min)


def _clip_reached(y0: float, alpha: np.ndarray, lag_max: np.ndarray, lag_min: np.ndarray,
                  bound: float) -> np.ndarray:
    """Whether ``y0 + alpha * L_d`` leaves ``[-b, b]`` anywhere; shape (len(alpha), len(d))."""
    a = alpha[:, None]
    high = y0 + np.maximum(a * lag_max[None, :], a * lag_min[None, :])
    low = y0 + np.minimum(a * lag_max[None, :], a * lag_min[None, :])
    return (high > bound) | (low < -bound)


def grid_squared_errors(
    case: LateralCase,
    *,
    sample_time_s: float = 0.02,
    bound_m: float | None = None,
    alpha_grid: ArrayLike = PAPER_ALPHA_GRID,
    tau_grid_s: ArrayLike = PAPER_TAU_GRID_S,
) -> np.ndarray:
    """Squared error of Eq. 5 against the ego's offsets at every grid point (exact).

    Args:
        case: The case.
        sample_time_s: Sample time Ts [s].
        bound_m: Safe bound [m]; ``None``: no clipping.
        alpha_grid: Alphas [-] in [-1, 1], shape (p,).
        tau_grid_s: Taus [s] in [0, 2], shape (q,).

    Returns:
        ``sum_k (y(k) - yhat(k))^2`` [m^2], shape (p, q).
    """
    ts = _check_sample_time(sample_time_s)
    bound = _check_bound(bound_m)
    alphas = _check_grid("alpha_grid", alpha_grid, -1.0, 1.0, "")
    taus = _check_grid("tau_grid_s", tau_grid_s, 0.0, _MAX_TAU_S, "s")
    return _grid_sse(case, ts, bound, alphas, taus)


def _grid_sse(case: LateralCase, ts: float, bound: float, alphas: np.ndarray,
              taus: np.ndarray) -> np.ndarray:
    stats = _delay_stats(case, delay_samples(taus, ts))
    a = alphas[:, None]
    sse = stats.s_rr - 2.0 * a * stats.s_rl[None, :] + a * a * stats.s_ll[None, :]
    if math.isfinite(bound):
        clipped = _clip_reached(stats.y0, alphas, stats.lag_max, stats.lag_min, bound)
        if clipped.any():
            # Only these grid points need Eq. 5 sample by sample, with the clip.
            ia, it = np.nonzero(clipped)
            used, rows = np.unique(it, return_inverse=True)
            lag = _lagged_leader(case, taus[used], ts)[rows]
            prediction = np.clip(stats.y0 + alphas[ia, None] * lag, -bound, bound)
            sse[ia, it] = np.sum((case.ego_offset_m[None, :] - prediction) ** 2, axis=1)
    # The quadratic form can round a true 0 to a tiny negative number.
    return np.maximum(sse, 0.0)


def fit_cases_grid(
    cases: Sequence[LateralCase],
    *,
    sample_time_s: float = 0.02,
    bound_m: float | None = None,
    alpha_grid: ArrayLike = PAPER_ALPHA_GRID,
    tau_grid_s: ArrayLike = PAPER_TAU_GRID_S,
) -> CaseGridFit:
    """The paper's per-case grid search (exact on the grid).

    Args:
        cases: The cases.
        sample_time_s: Sample time Ts [s].
        bound_m: Safe bound [m]; ``None``: no clipping.
        alpha_grid: Alphas [-] in [-1, 1] (default: the paper's 0 to 1 by 0.05).
        tau_grid_s: Taus [s] in [0, 2] (default: the paper's 0.05 to 2 by 0.05).

    Returns:
        Best (alpha, tau) and its error per case, in case order.
    """
    cases = _as_cases(cases)
    ts = _check_sample_time(sample_time_s)
    bound = _check_bound(bound_m)
    alphas = _check_grid("alpha_grid", alpha_grid, -1.0, 1.0, "")
    taus = _check_grid("tau_grid_s", tau_grid_s, 0.0, _MAX_TAU_S, "s")
    n = len(cases)
    best_alpha, best_tau, best_sse, rmse = (np.empty(n) for _ in range(4))
    for i, case in enumerate(cases):
        sse = _grid_sse(case, ts, bound, alphas, taus)
        ia, it = np.unravel_index(int(np.argmin(sse)), sse.shape)
        best_alpha[i], best_tau[i], best_sse[i] = alphas[ia], taus[it], sse[ia, it]
        rmse[i] = math.sqrt(best_sse[i] / case.n_samples)
    return CaseGridFit(alpha=best_alpha, tau_s=best_tau, sse_m2=best_sse, rmse_m=rmse)


def _fit_rmse(cases: Sequence[LateralCase], alpha: float, tau_s: float, ts: float,
              bound: float) -> float:
    """RMS error of Eq. 5 with one (alpha, tau) over the cases [m]."""
    if not cases:
        return math.nan
    sse, count = 0.0, 0
    for case in cases:
        prediction = lateral_reference_trajectory(
            case.leader_offset_m, alpha, tau_s, sample_time_s=ts,
            initial_offset_m=float(case.ego_offset_m[0]),
            bound_m=None if math.isinf(bound) else bound,
        )
        sse += float(np.sum((case.ego_offset_m - prediction) ** 2))
        count += case.n_samples
    return math.sqrt(sse / count)


def fit_paper(
    cases: Sequence[LateralCase],
    affected: ArrayLike,
    *,
    sample_time_s: float = 0.02,
    bound_m: float | None = None,
    grid_fit: CaseGridFit | None = None,
) -> LateralFit:
    """The paper's driver parameters: means of the per-case grid optima over affected cases.

    A driver without affected cases gets alpha = tau = 0 (no evidence of a response).

    Args:
        cases: All cases of the driver.
        affected: Affected flag per case, shape (n_cases,).
        sample_time_s: Sample time Ts [s].
        bound_m: Safe bound [m]; ``None``: no clipping.
        grid_fit: The result of :func:`fit_cases_grid` on ``cases`` if already computed.

    Returns:
        The fit (``method="paper"``); ``rmse_m`` is that of the mean (alpha, tau) over the
        affected cases.
    """
    cases = _as_cases(cases)
    ts = _check_sample_time(sample_time_s)
    bound = _check_bound(bound_m)
    flags = np.asarray(affected, dtype=bool)
    if flags.shape != (len(cases),):
        raise ConfigError(f"affected has shape {flags.shape}, expected ({len(cases)},)")
    if grid_fit is None:
        grid_fit = fit_cases_grid(cases, sample_time_s=ts, bound_m=bound_m)
    elif grid_fit.alpha.shape != (len(cases),):
        raise ConfigError(
            f"grid_fit covers {grid_fit.alpha.shape[0]} cases, expected {len(cases)}"
        )
    if not flags.any():
        return LateralFit(alpha=0.0, tau_s=0.0, method="paper", n_cases=0, rmse_m=math.nan)
    alpha = float(np.mean(grid_fit.alpha[flags]))
    tau = float(np.mean(grid_fit.tau_s[flags]))
    chosen = [case for case, flag in zip(cases, flags) if flag]
    return LateralFit(
        alpha=alpha, tau_s=tau, method="paper", n_cases=int(flags.sum()),
        rmse_m=_fit_rmse(chosen, alpha, tau, ts, bound),
    )


def fine_tau_grid_s(sample_time_s: float, max_tau_s: float = _MAX_TAU_S) -> np.ndarray:
    """Every whole-sample delay in ``(0, max_tau_s]`` [s]: ``Ts, 2 Ts, ...``.

    A grid finer than the sample time would only repeat delays (``d = round(tau / Ts)``).
    """
    ts = _check_sample_time(sample_time_s)
    n = int(math.floor(max_tau_s / ts + 1e-9))
    if n < 1:
        raise ConfigError(f"sample_time_s = {ts} s leaves no delay in (0, {max_tau_s}] s")
    return np.arange(1, n + 1) * ts


def fit_pooled(
    cases: Sequence[LateralCase],
    *,
    sample_time_s: float = 0.02,
    bound_m: float | None = None,
    tau_grid_s: ArrayLike | None = None,
    alpha_range: tuple[float, float] = (0.0, 1.0),
    max_iterations: int = 20,
) -> LateralFit:
    """Joint least-squares alpha and tau over all cases (see the module docstring).

    Args:
        cases: All cases of the driver (affected or not).
        sample_time_s: Sample time Ts [s].
        bound_m: Safe bound [m]; ``None``: no clipping.
        tau_grid_s: Candidate taus [s] in [0, 2]; default :func:`fine_tau_grid_s`.
        alpha_range: Limits of alpha [-], within [-1, 1].
        max_iterations: Most fixed-point iterations for the clipped samples.

    Returns:
        The fit (``method="pooled"``). When the best alpha is 0 (also with no case, or a
        leader that never moves) tau is reported as 0, since no delay is identifiable.

    Raises:
        ConfigError: A parameter is out of range.
    """
    cases = _as_cases(cases)
    ts = _check_sample_time(sample_time_s)
    bound = _check_bound(bound_m)
    taus = fine_tau_grid_s(ts) if tau_grid_s is None else _check_grid(
        "tau_grid_s", tau_grid_s, 0.0, _MAX_TAU_S, "s"
    )
    low, high = (float(v) for v in alpha_range)
    if not (-1.0 <= low <= high <= 1.0):
        raise ConfigError(f"alpha_range = {alpha_range!r} must satisfy -1 <= low <= high <= 1")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 1:
        raise ConfigError(f"max_iterations = {max_iterations!r} must be an integer >= 1")
    if not cases:
        return LateralFit(alpha=0.0, tau_s=0.0, method="pooled", n_cases=0, rmse_m=math.nan)

    stats = [_delay_stats(case, delay_samples(taus, ts)) for case in cases]
    y0 = np.array([st.y0 for st in stats])
    s_rl = np.array([st.s_rl for st in stats])  # (cases, taus)
    s_ll = np.array([st.s_ll for st in stats])
    s_rr = np.array([st.s_rr for st in stats])
    lag_max = np.array([st.lag_max for st in stats])
    lag_min = np.array([st.lag_min for st in stats])

    def solve(num: np.ndarray, den: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            alpha = np.where(den > 0.0, num / den, 0.0)
        return np.clip(alpha, low, high)

    def clipped_cases(alpha: np.ndarray) -> np.ndarray:
        """(cases, taus): whether a case reaches the bound at a tau with that tau's alpha."""
        a = alpha[None, :]
        top = y0[:, None] + np.maximum(a * lag_max, a * lag_min)
        bottom = y0[:, None] + np.minimum(a * lag_max, a * lag_min)
        return (top > bound) | (bottom < -bound)

    def evaluate(alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Clipped error per tau, and the sums over the samples unclipped at ``alpha``."""
        a = alpha[None, :]
        sse_cases = s_rr[:, None] - 2.0 * a * s_rl + a * a * s_ll
        num, den = s_rl.copy(), s_ll.copy()
        if not math.isfinite(bound):
            return np.maximum(sse_cases.sum(axis=0), 0.0), num.sum(axis=0), den.sum(axis=0)
        clipped = clipped_cases(alpha)
        for c in np.nonzero(clipped.any(axis=1))[0]:
            # Only the (case, tau) pairs that reach the bound need Eq. 5 sample by sample.
            cols = np.nonzero(clipped[c])[0]
            case = cases[c]
            lag = _lagged_leader(case, taus[cols], ts)
            raw = y0[c] + alpha[cols, None] * lag
            free = np.abs(raw) <= bound  # samples where the clip is not active
            prediction = np.clip(raw, -bound, bound)
            sse_cases[c, cols] = np.sum((case.ego_offset_m - prediction) ** 2, axis=1)
            residual = case.ego_offset_m - y0[c]
            num[c, cols] = np.sum(np.where(free, lag * residual, 0.0), axis=1)
            den[c, cols] = np.sum(np.where(free, lag * lag, 0.0), axis=1)
        return np.maximum(sse_cases.sum(axis=0), 0.0), num.sum(axis=0), den.sum(axis=0)

    alpha = solve(s_rl.sum(axis=0), s_ll.sum(axis=0))
    best_alpha = alpha
    best_sse, num, den = evaluate(alpha)
    if math.isfinite(bound):
        for _ in range(max_iterations - 1):
            new_alpha = solve(num, den)
            if np.array_equal(new_alpha, alpha):
                break
            alpha = new_alpha
            sse, num, den = evaluate(alpha)
            better = sse < best_sse
            best_sse = np.where(better, sse, best_sse)
            best_alpha = np.where(better, alpha, best_alpha)
    i = int(np.argmin(best_sse))
    n_samples = sum(case.n_samples for case in cases)
    fitted_alpha, fitted_tau = float(best_alpha[i]), float(taus[i])
    if fitted_alpha == 0.0:
        # No response: every delay fits equally well, and 0 is the profile's "none".
        fitted_tau = 0.0
    return LateralFit(
        alpha=fitted_alpha,
        tau_s=fitted_tau,
        method="pooled",
        n_cases=len(cases),
        rmse_m=math.sqrt(float(best_sse[i]) / n_samples),
    )
