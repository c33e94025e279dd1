"""Calibrating the IDM on recorded car-following pairs: :class:`IDMCalibrator`.

A scikit-learn style estimator: differential evolution over the IDM parameters (and a
reaction time) minimising the spacing RMSPE of the closed-loop simulation
(:mod:`personalization.idm_simulation`), optionally with a Gaussian prior
(:class:`ParameterPrior`, :func:`pooled_prior`). Also the paper's T_p-only baseline
(:func:`fit_time_headway_only`) and the shared headway rule on a pair
(:func:`rule_time_headway`). The bounds, their reasons and the measured figures are in
``docs/car-following-calibration.md``; leave-one-out validation is
:mod:`personalization.idm_validation`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import partial

import numpy as np
from scipy.optimize import OptimizeResult, differential_evolution, minimize

from controllers.idm import IDMParams
from hwp_env.checks import check_scalar
from hwp_env.units import KMH
from personalization.car_following import CarFollowingPair
from personalization.headway import SteadyFollowingRule, steady_following_mask
from personalization.idm_simulation import (
    PARAM_NAMES,
    SIM_NAMES,
    as_pairs,
    PairBatch,
    simulate_batch,
    simulation_vector,
    params_from_vector,
    params_to_vector,
    simulate_gap,
)

__all__ = [
    "DEFAULT_BOUNDS",
    "FIXED_EXPONENT",
    "PHYSICAL_BOUNDS",
    "IDMCalibrator",
    "ParameterPrior",
    "fit_time_headway_only",
    "pooled_prior",
    "rule_time_headway",
    "table1_params",
]

#: Search bounds of the calibration: wide enough for any passenger car, narrow enough to
#: exclude unphysical fits (the reasons per parameter are in docs/car-following-calibration.md).
DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "desired_speed_mps": (5.0, 50.0),
    "time_headway_s": (0.1, 4.0),
    "max_accel_mps2": (0.1, 4.0),
    "comfort_decel_mps2": (0.1, 5.0),
    "jam_distance_m": (0.0, 10.0),
    "jam_distance_nonlinear_m": (0.0, 15.0),
    "accel_exponent": (1.0, 8.0),
    "reaction_time_s": (0.0, 2.0),
}

#: The exponent the paper and most calibrations use; fixed unless ``fit_exponent=True``.
FIXED_EXPONENT = 4.0


def table1_params(time_headway_s: float) -> IDMParams:
    """The paper's Table 1 IDM with the given time headway T_p [s]."""
    return IDMParams(
        desired_speed_mps=120.0 * KMH,
        time_headway_s=time_headway_s,
        max_accel_mps2=0.73,
        comfort_decel_mps2=1.67,
        accel_exponent=4.0,
        jam_distance_m=2.0,
        jam_distance_nonlinear_m=0.0,
    )


@dataclass(frozen=True)
class ParameterPrior:
    """A Gaussian prior on the calibrated parameters, as a penalty added to the objective.

    The calibration minimises ``objective + weight * mean_i(z_i^2)`` over the fitted
    parameters ``i`` that the prior names, with ``z_i = (p_i - centre_i) / scale_i``, or,
    with ``log_space=True``, ``z_i = (log(p_i + 1) - log(centre_i + 1)) / scale_i``
    (``scale`` then in units of log(1 + p), so that relative deviations count).

    Attributes:
        centre: Parameter name (:data:`SIM_NAMES`) -> prior centre (``IDMParams`` units).
        scale: Parameter name -> prior spread (> 0).
        weight: Penalty weight (>= 0); 0 disables the prior.
        log_space: Whether ``z`` is measured on log(1 + p).
    """

    centre: Mapping[str, float]
    scale: Mapping[str, float]
    weight: float = 1e-3
    log_space: bool = False

    def __post_init__(self) -> None:
        unknown = (set(self.centre) | set(self.scale)) - set(SIM_NAMES)
        if unknown:
            raise ValueError(f"ParameterPrior: unknown parameter(s) {sorted(unknown)}")
        if set(self.centre) != set(self.scale):
            raise ValueError("ParameterPrior: centre and scale must name the same parameters")
        for name, scale in self.scale.items():
            check_scalar(scale, f"ParameterPrior.scale[{name!r}]", min_val=0.0, include_boundaries="neither")
        check_scalar(self.weight, "ParameterPrior.weight", min_val=0.0)

    def transform(self, values: np.ndarray) -> np.ndarray:
        """The prior's coordinate of parameter values (identity or log(1 + p))."""
        return np.log1p(values) if self.log_space else values


def pooled_prior(
    fitted: Sequence[IDMParams | Mapping[str, float]],
    *,
    weight: float = 1e-3,
    min_scale_fraction: float = 0.05,
    log_space: bool = False,
) -> ParameterPrior:
    """A prior pooled over other calibrations: robust centre and spread per parameter.

    Centre: the median; scale: 1.4826 * median absolute deviation, at least
    ``min_scale_fraction`` of the parameter's bound width (so that a parameter every fit
    puts on one bound does not get an infinitely sharp prior). With ``log_space`` both
    are taken on log(1 + p).

    Args:
        fitted: ``IDMParams`` (no reaction time) or mappings name -> value over
            :data:`SIM_NAMES` (e.g. ``IDMCalibrator.calibrated_``).
    """
    if not fitted:
        raise ValueError("pooled_prior needs at least one calibrated parameter set")
    rows = [
        {**{n: getattr(f, n) for n in PARAM_NAMES}, "reaction_time_s": 0.0}
        if isinstance(f, IDMParams)
        else dict(f)
        for f in fitted
    ]
    names = [n for n in SIM_NAMES if all(n in r for r in rows)]
    values = np.array([[r[n] for n in names] for r in rows], dtype=float)
    lo = np.array([DEFAULT_BOUNDS[n][0] for n in names])
    hi = np.array([DEFAULT_BOUNDS[n][1] for n in names])
    if log_space:
        values, lo, hi = np.log1p(values), np.log1p(lo), np.log1p(hi)
    centre = np.median(values, axis=0)
    mad = 1.4826 * np.median(np.abs(values - centre), axis=0)
    scale = np.maximum(mad, min_scale_fraction * (hi - lo))
    if log_space:
        centre = np.expm1(centre)
    return ParameterPrior(
        centre=dict(zip(names, centre.tolist())),
        scale=dict(zip(names, scale.tolist())),
        weight=weight,
        log_space=log_space,
    )


#: Bounds known a priori from published IDM calibrations and vehicle physics, tighter
#: than :data:`DEFAULT_BOUNDS` where one pair cannot tell the parameters apart (T against
#: s0 and s1): T 0.5 .. 3 s, a 0.3 .. 3 m/s^2, b 0.3 .. 4 m/s^2, s0 0.5 .. 6 m, s1 0 .. 5 m.
PHYSICAL_BOUNDS: dict[str, tuple[float, float]] = {
    "time_headway_s": (0.5, 3.0),
    "max_accel_mps2": (0.3, 3.0),
    "comfort_decel_mps2": (0.3, 4.0),
    "jam_distance_m": (0.5, 6.0),
    "jam_distance_nonlinear_m": (0.0, 5.0),
}


class IDMCalibrator:
    """Fits the IDM to one or several pairs of one driver by differential evolution.

    Follows scikit-learn's estimator rules: ``__init__`` only stores its arguments,
    :meth:`fit` returns ``self``, learned attributes end in ``_``.

    Args:
        fit_exponent: Also fit delta; when False (default) delta is fixed at 4.
        fit_reaction_time: Also fit the reaction time tau (0 .. 2 s); when False tau = 0.
        fixed: Parameter name (:data:`SIM_NAMES`) -> value held fixed (overrides
            ``fit_exponent`` and ``fit_reaction_time``).
        bounds: Parameter name -> (low, high) replacing :data:`DEFAULT_BOUNDS` entries.
        prior: Optional :class:`ParameterPrior` (regularises fits to short pairs).
        pair_weighting: ``"samples"``: one pooled RMSPE over all samples of all pairs
            (long pairs weigh more); ``"equal"``: the mean of the pairs' squared RMSPEs.
        popsize: Population per fitted parameter (scipy's ``popsize``).
        maxiter: Maximum number of generations.
        tol: Relative convergence tolerance of the population's objective spread.
        polish: Refine the best member with L-BFGS-B (vectorised finite differences).
        random_state: Seed of the optimiser (int).

    Attributes:
        params_: Fitted :class:`~controllers.idm.IDMParams`.
        reaction_time_s_: Fitted (or fixed) reaction time [s].
        calibrated_: Every parameter (:data:`SIM_NAMES`) -> value, fitted or fixed.
        rmspe_: Pooled spacing RMSPE of the fit on the calibration pairs.
        objective_: Final objective (squared error measure plus the prior penalty).
        fitted_names_: Names of the fitted parameters.
        n_generations_: Differential-evolution generations used.
        pair_ids_: Ids of the calibration pairs.
    """

    def __init__(
        self,
        *,
        fit_exponent: bool = False,
        fit_reaction_time: bool = True,
        fixed: Mapping[str, float] | None = None,
        bounds: Mapping[str, tuple[float, float]] | None = None,
        prior: ParameterPrior | None = None,
        pair_weighting: str = "samples",
        popsize: int = 12,
        maxiter: int = 60,
        tol: float = 1e-4,
        polish: bool = True,
        random_state: int = 0,
    ) -> None:
        self.fit_exponent = fit_exponent
        self.fit_reaction_time = fit_reaction_time
        self.fixed = fixed
        self.bounds = bounds
        self.prior = prior
        self.pair_weighting = pair_weighting
        self.popsize = popsize
        self.maxiter = maxiter
        self.tol = tol
        self.polish = polish
        self.random_state = random_state

    def _space(self) -> tuple[list[str], np.ndarray, dict[str, float]]:
        fixed = {} if self.fit_exponent else {"accel_exponent": FIXED_EXPONENT}
        if not self.fit_reaction_time:
            fixed["reaction_time_s"] = 0.0
        fixed.update(self.fixed or {})
        bounds = dict(DEFAULT_BOUNDS)
        bounds.update(self.bounds or {})
        unknown = (set(fixed) | set(bounds)) - set(SIM_NAMES)
        if unknown:
            raise ValueError(f"IDMCalibrator: unknown parameter(s) {sorted(unknown)}")
        if self.pair_weighting not in ("samples", "equal"):
            raise ValueError(
                f"IDMCalibrator.pair_weighting={self.pair_weighting!r}; use 'samples' or 'equal'"
            )
        names = [n for n in SIM_NAMES if n not in fixed]
        if not names:
            raise ValueError("IDMCalibrator: every parameter is fixed; nothing to fit")
        for n in names:
            low = check_scalar(bounds[n][0], f"IDMCalibrator.bounds[{n!r}][0]")
            check_scalar(bounds[n][1], f"IDMCalibrator.bounds[{n!r}][1]", min_val=low, include_boundaries="neither")
        limits = np.array([bounds[n] for n in names], dtype=float)
        return names, limits, fixed

    def fit(self, pairs: CarFollowingPair | Sequence[CarFollowingPair],
            sample_weight: np.ndarray | Sequence[np.ndarray] | None = None) -> IDMCalibrator:
        """Calibrate on ``pairs`` (jointly when several). Returns ``self``.

        ``sample_weight`` (one array per pair, or one array for one pair) weighs each
        sample's squared spacing error, e.g. the block multiplicities of a bootstrap
        (:mod:`personalization.identifiability`); the simulation still runs the whole pair.
        """
        pairs = as_pairs(pairs)
        names, limits, fixed = self._space()
        if isinstance(sample_weight, np.ndarray) and sample_weight.ndim == 1:
            sample_weight = [sample_weight]
        batch = PairBatch.of(pairs, sample_weight)
        total_obs_sq = float(batch.obs_sq.sum())
        # Row weights of the per-pair squared errors: pooled RMSPE^2 or mean of RMSPE^2.
        if self.pair_weighting == "equal":
            pair_w = (1.0 / (len(pairs) * batch.obs_sq))[:, None]
        else:
            pair_w = np.full((len(pairs), 1), 1.0 / total_obs_sq)
        index = [SIM_NAMES.index(n) for n in names]
        base = np.array([fixed.get(n, 0.0) for n in SIM_NAMES])
        prior = self.prior
        if prior is not None and prior.weight > 0.0:
            named = [n for n in names if n in prior.centre]
            p_idx = [names.index(n) for n in named]
            p_centre = prior.transform(np.array([prior.centre[n] for n in named]))[:, None]
            p_scale = np.array([prior.scale[n] for n in named])[:, None]
            p_weight = prior.weight
        else:
            p_idx, p_weight = [], 0.0

        def objective(x: np.ndarray) -> np.ndarray:
            x = np.asarray(x, dtype=float)
            flat = x.ndim == 1
            x = x[:, None] if flat else x
            theta = np.repeat(base[:, None], x.shape[1], axis=1)
            theta[index] = x
            sse, _ = simulate_batch(batch, theta)
            value = (sse * pair_w).sum(axis=0)
            if p_idx:
                z = (prior.transform(x[p_idx]) - p_centre) / p_scale  # type: ignore[union-attr]
                value = value + p_weight * np.mean(z * z, axis=0)
            return value[0] if flat else value

        result = differential_evolution(
            objective,
            limits,
            popsize=self.popsize,
            maxiter=self.maxiter,
            tol=self.tol,
            rng=np.random.default_rng(self.random_state),
            init="sobol",
            polish=partial(_polish_vectorised, objective) if self.polish else False,
            vectorized=True,
            updating="deferred",
        )
        theta = base.copy()
        theta[index] = np.clip(result.x, limits[:, 0], limits[:, 1])
        self.params_ = params_from_vector(theta[:7])
        self.reaction_time_s_ = float(theta[7])
        self.calibrated_ = dict(zip(SIM_NAMES, theta.tolist()))
        sse, _ = simulate_batch(batch, theta[:, None])
        self.rmspe_ = float(np.sqrt(sse.sum() / total_obs_sq))
        self.objective_ = float(result.fun)
        self.fitted_names_ = tuple(names)
        self.n_generations_ = int(result.nit)
        self.pair_ids_ = tuple(p.pair_id for p in pairs)
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "params_"):
            from sklearn.exceptions import NotFittedError

            raise NotFittedError("IDMCalibrator is not fitted yet; call fit(pairs) first")

    def predict(self, pair: CarFollowingPair) -> np.ndarray:
        """Simulated net gap [m] of ``pair`` under the fitted parameters."""
        self._check_fitted()
        return simulate_gap(pair, self.params_, self.reaction_time_s_)

    def rmspe(self, pairs: CarFollowingPair | Sequence[CarFollowingPair]) -> float:
        """Pooled spacing RMSPE of the fitted parameters on ``pairs`` (lower is better)."""
        self._check_fitted()
        pairs = as_pairs(pairs)
        sse, _ = simulate_batch(PairBatch.of(pairs), simulation_vector(self.params_, self.reaction_time_s_)[:, None])
        return float(np.sqrt(sse.sum() / sum(float(np.sum(p.gap_m**2)) for p in pairs)))


def _polish_vectorised(
    objective: object, fun: object, x0: np.ndarray, *, bounds: object = None, **_: object
) -> OptimizeResult:
    """L-BFGS-B from the best member, gradients by one vectorised call per iteration.

    scipy passes its own wrapper of the objective as ``fun``; the vectorised objective is
    bound first with ``functools.partial`` so that value and forward differences of every
    parameter cost one simulation.
    """
    x0 = np.asarray(x0, dtype=float)
    lo = np.asarray(bounds.lb, dtype=float)  # type: ignore[attr-defined]
    hi = np.asarray(bounds.ub, dtype=float)  # type: ignore[attr-defined]
    step = 1e-6 * np.maximum(np.abs(x0), 1.0)

    def value_and_grad(x: np.ndarray) -> tuple[float, np.ndarray]:
        # Step towards the interior at an upper bound so every point stays feasible.
        h = np.where(x + step > hi, -step, step)
        points = np.repeat(x[:, None], x.size + 1, axis=1)
        points[np.arange(x.size), np.arange(1, x.size + 1)] += h
        values = objective(points)  # type: ignore[operator]
        return float(values[0]), (values[1:] - values[0]) / h

    result = minimize(
        value_and_grad,
        x0,
        jac=True,
        method="L-BFGS-B",
        bounds=list(zip(lo, hi)),
        options={"maxiter": 100},
    )
    # scipy keeps the polished point only if ``success``; running out of iterations
    # still gives a feasible point that scipy accepts only when it is better.
    result.success = bool(np.isfinite(result.fun))
    return result


def rule_time_headway(
    pair: CarFollowingPair, rule: SteadyFollowingRule = SteadyFollowingRule()
) -> float | None:
    """T_p of one pair by the shared headway rule, all its speeds taken as one band.

    Returns ``None`` when fewer than ``rule.min_samples`` samples are steady following.
    """
    mask = steady_following_mask(
        pair.time_s, pair.gap_m, pair.follower_speed_mps, pair.leader_speed_mps, rule=rule
    )
    if mask.sum() < rule.min_samples:
        return None
    return float(np.mean(pair.gap_m[mask] / pair.follower_speed_mps[mask]))


def fit_time_headway_only(
    pairs: CarFollowingPair | Sequence[CarFollowingPair],
    *,
    bounds: tuple[float, float] = DEFAULT_BOUNDS["time_headway_s"],
    n_grid: int = 400,
) -> tuple[IDMParams, float]:
    """The paper's T_p-only fit: T minimising the spacing RMSPE, Table 1's other values.

    A vectorised grid search (one simulation for ``n_grid`` values of T) followed by a
    finer grid around the best value.

    Returns:
        (fitted parameters, RMSPE on ``pairs``).
    """
    pairs = as_pairs(pairs)
    batch = PairBatch.of(pairs)
    base = params_to_vector(table1_params(1.0))
    lo, hi = bounds
    for _ in range(2):
        grid = np.linspace(lo, hi, n_grid)
        theta = np.repeat(base[:, None], n_grid, axis=1)
        theta[PARAM_NAMES.index("time_headway_s")] = grid
        sse, _ = simulate_batch(batch, theta)
        best = int(np.argmin(sse.sum(axis=0)))
        step = grid[1] - grid[0]
        lo, hi = max(bounds[0], grid[best] - step), min(bounds[1], grid[best] + step)
    params = table1_params(float(grid[best]))
    return params, float(np.sqrt(sse.sum(axis=0)[best] / batch.obs_sq.sum()))
