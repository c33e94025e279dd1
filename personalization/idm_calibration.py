"""Calibrating the IDM on recorded car-following pairs.

The follower is simulated in closed loop: it starts from its recorded position and speed,
the recorded leader trajectory drives it, and its acceleration is the pilot's own
:func:`controllers.idm.idm_acceleration_array`. The simulation is integrated with the
ballistic scheme (constant acceleration over each sample interval, the speed stopped at 0)
and vectorised over parameter sets, so a differential-evolution generation costs one pass
over the samples, whatever the population size.

The objective is the root mean square percentage error of the spacing (net gap),

    RMSPE = sqrt(sum_k (s_sim,k - s_obs,k)^2 / sum_k s_obs,k^2),

summed over every sample of every pair of a joint fit (longer pairs weigh more).

Parameters and bounds (:data:`DEFAULT_BOUNDS`; wide enough for any passenger car, narrow
enough to exclude unphysical fits):

    ==========================  ==========  ============  ================================
    parameter                   symbol      bounds        why
    ==========================  ==========  ============  ================================
    desired_speed_mps           v0          5 .. 50 m/s   18 .. 180 km/h
    time_headway_s              T           0.1 .. 4 s    shortest to most cautious
    max_accel_mps2              a           0.1 .. 4      passenger-car range
    comfort_decel_mps2          b           0.1 .. 5      below an emergency stop
    jam_distance_m              s0          0 .. 10 m     standstill gap
    jam_distance_nonlinear_m    s1          0 .. 15 m     Treiber's s1 term
    accel_exponent              delta       1 .. 8        fixed at 4 by default
    ==========================  ==========  ============  ================================

``delta`` is fixed at 4 by default (``fit_exponent=False``): the pairs rarely approach the
desired speed, so delta is barely identifiable and fitting it does not lower the
validation error (see ``docs/car-following-calibration.md``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial

import numpy as np
from scipy.optimize import OptimizeResult, differential_evolution, minimize

from controllers.idm import IDMParams, idm_acceleration_array
from personalization.car_following import CarFollowingPair
from personalization.headway import SteadyFollowingRule, steady_following_mask

__all__ = [
    "DEFAULT_BOUNDS",
    "PARAM_NAMES",
    "PHYSICAL_BOUNDS",
    "SIM_NAMES",
    "IDMCalibrator",
    "ParameterPrior",
    "ValidationResult",
    "fit_time_headway_only",
    "leave_one_out",
    "params_from_vector",
    "params_to_vector",
    "pooled_prior",
    "rule_time_headway",
    "simulate_gap",
    "simulate_gaps",
    "spacing_rmspe",
    "table1_params",
]

#: IDM parameters in the order of every parameter vector here (``IDMParams`` field names).
PARAM_NAMES: tuple[str, ...] = (
    "desired_speed_mps",
    "time_headway_s",
    "max_accel_mps2",
    "comfort_decel_mps2",
    "jam_distance_m",
    "jam_distance_nonlinear_m",
    "accel_exponent",
)

#: Rows of a simulation parameter array: the IDM parameters, then the reaction time.
SIM_NAMES: tuple[str, ...] = (*PARAM_NAMES, "reaction_time_s")

#: Search bounds of the calibration (see the module docstring for the reasons).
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
        desired_speed_mps=120.0 / 3.6,
        time_headway_s=time_headway_s,
        max_accel_mps2=0.73,
        comfort_decel_mps2=1.67,
        accel_exponent=4.0,
        jam_distance_m=2.0,
        jam_distance_nonlinear_m=0.0,
    )


def params_to_vector(params: IDMParams) -> np.ndarray:
    """``IDMParams`` -> vector in :data:`PARAM_NAMES` order."""
    return np.array([getattr(params, name) for name in PARAM_NAMES], dtype=float)


def params_from_vector(vector: Sequence[float] | np.ndarray) -> IDMParams:
    """Vector in :data:`PARAM_NAMES` order -> ``IDMParams``."""
    return IDMParams(**{name: float(value) for name, value in zip(PARAM_NAMES, vector)})


# --------------------------------------------------------------------------- simulation


@dataclass(frozen=True)
class _Batch:
    """Pairs padded to one length: time along axis 0, pair along axis 1, a trailing axis
    of length 1 that broadcasts against the parameter sets."""

    lead_rear_m: np.ndarray  # (n, P, 1) leader position - vehicle length
    leader_speed_mps: np.ndarray  # (n, P, 1)
    dt_s: np.ndarray  # (n - 1, P, 1), 0 past a pair's end so its state freezes
    offset_m: np.ndarray  # (n, P, 1) leader position - length - observed gap
    valid: np.ndarray  # (n, P, 1) float 0/1
    padded: bool  # whether any pair is shorter than the batch
    x0_m: np.ndarray  # (P, 1)
    v0_mps: np.ndarray  # (P, 1)
    obs_sq: np.ndarray  # (P,) sum of squared observed gaps
    time_s: np.ndarray  # (n, P) time since each pair's start, padded strictly increasing
    uniform_dt_s: np.ndarray | None  # (P,) each pair's constant step, None if any varies

    @classmethod
    def of(cls, pairs: Sequence[CarFollowingPair]) -> _Batch:
        n = max(p.n_samples for p in pairs)
        size = (n, len(pairs), 1)
        rear, lead_v, offset = np.zeros(size), np.zeros(size), np.zeros(size)
        valid, dt = np.zeros(size), np.zeros((n - 1, len(pairs), 1))
        time = np.zeros((n, len(pairs)))
        for j, p in enumerate(pairs):
            m = p.n_samples
            rear[:m, j, 0] = p.leader_position_m - p.vehicle_length_m
            rear[m:, j, 0] = rear[m - 1, j, 0]
            lead_v[:m, j, 0] = p.leader_speed_mps
            lead_v[m:, j, 0] = p.leader_speed_mps[-1]
            offset[:m, j, 0] = p.leader_position_m - p.vehicle_length_m - p.gap_m
            valid[:m, j, 0] = 1.0
            dt[: m - 1, j, 0] = np.diff(p.time_s)
            time[:m, j] = p.time_s - p.time_s[0]
            time[m:, j] = time[m - 1, j] + np.arange(1, n - m + 1)
        steps = [np.diff(p.time_s) for p in pairs]
        uniform = (
            np.array([float(np.mean(d)) for d in steps])
            if all(np.ptp(d) <= 1e-6 * np.mean(d) for d in steps)
            else None
        )
        return cls(
            lead_rear_m=rear,
            leader_speed_mps=lead_v,
            dt_s=dt,
            offset_m=offset,
            valid=valid,
            padded=len({p.n_samples for p in pairs}) > 1,
            x0_m=np.array([[p.follower_position_m[0]] for p in pairs]),
            v0_mps=np.array([[p.follower_speed_mps[0]] for p in pairs]),
            obs_sq=np.array([float(np.sum(p.gap_m**2)) for p in pairs]),
            time_s=time,
            uniform_dt_s=uniform,
        )


def _run(batch: _Batch, theta: np.ndarray, keep: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop simulation of every pair for every parameter column of ``theta``.

    With a reaction time tau > 0 the follower applies at time t the IDM acceleration of
    its state at t - tau (gap, own speed and approach rate all tau old; Treiber's reaction
    time), linearly interpolated between samples. Before t0 + tau the acceleration of the
    initial state is applied: nothing of the recording before t0 is used.

    Args:
        batch: Stacked pairs.
        theta: Parameters, shape (7, S) or (8, S), rows in :data:`SIM_NAMES` order (7
            rows: no reaction time).
        keep: Also return the simulated gaps.

    Returns:
        (squared-error sums of shape (P, S), gaps of shape (n, P, S) or an empty array).
    """
    n, n_pairs, _ = batch.valid.shape
    n_sets = theta.shape[1]
    v0, t_h, a, b, s0, s1, delta = (row[None, :] for row in theta[:7])
    tau = theta[7] if theta.shape[0] > 7 else np.zeros(n_sets)
    delayed = bool(tau.max() > 0.0)
    if delayed:
        if tau.min() < 0.0:
            raise ValueError(f"reaction_time_s must be >= 0, got {tau.min()!r}")
        history = np.empty((n, n_pairs, n_sets))
        history_flat = history.reshape(-1)
        step = n_pairs * n_sets
        flat_js = np.arange(step).reshape(n_pairs, n_sets)
        if batch.uniform_dt_s is not None:
            # Constant steps: t - tau is k - L samples back, L = tau / dt, so the
            # interpolation weight is the same at every step and the index moves by one.
            lag = tau[None, :] / batch.uniform_dt_s[:, None]
            back = np.floor(-lag)
            weight = -lag - back
            offset = back.astype(np.intp) * step + flat_js
        else:
            # Pairs laid end to end on one increasing time axis, so that one np.interp
            # maps t - tau of every (pair, set) to a fractional index of its own pair.
            span = float(batch.time_s[-1].max()) + float(tau.max()) + 1.0
            shift = span * np.arange(n_pairs)
            axis_t = (batch.time_s + shift).T.ravel()
            axis_i = np.arange(n * n_pairs, dtype=float)
            base_i = (n * np.arange(n_pairs))[:, None]
            wanted = shift[:, None] - tau[None, :]
    x = np.repeat(batch.x0_m, n_sets, axis=1)
    v = np.repeat(batch.v0_mps, n_sets, axis=1)
    sse = np.zeros((n_pairs, n_sets))
    gaps = np.empty((n, n_pairs, n_sets)) if keep else np.empty(0)
    if keep:
        gaps[0] = batch.lead_rear_m[0] - x
    # One numpy pass per sample over all pairs and parameter sets; this loop is the whole
    # cost of a calibration, hence the terse in-place arithmetic.
    for k in range(n - 1):
        accel = idm_acceleration_array(
            v, batch.lead_rear_m[k] - x, v - batch.leader_speed_mps[k], v0, t_h, a, b, delta, s0, s1
        )
        if delayed:
            history[k] = accel
            if batch.uniform_dt_s is not None:
                now = k * step + flat_js
                i0 = offset + k * step
                i1 = np.maximum(np.minimum(i0 + step, now), flat_js)
                i0 = np.maximum(i0, flat_js)
                w = weight
            else:
                q = np.interp(batch.time_s[k][:, None] + wanted, axis_t, axis_i) - base_i
                np.clip(q, 0.0, k, out=q)
                i0 = q.astype(np.intp)
                w = q - i0
                i1 = np.minimum(i0 + 1, k) * step + flat_js
                i0 = i0 * step + flat_js
            accel = history_flat[i0] * (1.0 - w) + history_flat[i1] * w
        dt = batch.dt_s[k]
        dv = accel * dt
        v_next = v + dv
        if v_next.min() < 0.0:
            # Ballistic update with a stop: a follower that would reverse stops where its
            # speed reaches 0, after v^2 / (2 |accel|).
            stops = v_next < 0.0
            dx = np.where(stops, -v * v / (2.0 * np.where(stops, accel, -1.0)), (v + 0.5 * dv) * dt)
            v_next[stops] = 0.0
        else:
            dx = (v + 0.5 * dv) * dt
        x += dx
        v = v_next
        err = batch.offset_m[k + 1] - x
        if batch.padded:
            err *= batch.valid[k + 1]
        err *= err
        sse += err
        if keep:
            gaps[k + 1] = batch.lead_rear_m[k + 1] - x
    return sse, gaps


def _as_pairs(pairs: CarFollowingPair | Sequence[CarFollowingPair]) -> list[CarFollowingPair]:
    out = [pairs] if isinstance(pairs, CarFollowingPair) else list(pairs)
    if not out:
        raise ValueError("no car-following pair given")
    return out


def simulate_gaps(pair: CarFollowingPair, theta: np.ndarray) -> np.ndarray:
    """Simulated net gap [m] of ``pair`` for many parameter vectors at once.

    Args:
        pair: Recorded pair (leader trajectory and follower initial state are used).
        theta: Shape (7, S) or (7,) in :data:`PARAM_NAMES` order, or (8, S) or (8,) in
            :data:`SIM_NAMES` order (the last row the reaction time [s]).

    Returns:
        Shape (n_samples, S), or (n_samples,) for a 1-D ``theta``.
    """
    theta = np.asarray(theta, dtype=float)
    flat = theta.ndim == 1
    _, gaps = _run(_Batch.of([pair]), theta[:, None] if flat else theta, keep=True)
    gaps = gaps[: pair.n_samples, 0, :]
    return gaps[:, 0] if flat else gaps


def simulate_gap(pair: CarFollowingPair, params: IDMParams, reaction_time_s: float = 0.0) -> np.ndarray:
    """Simulated net gap [m] of the follower of ``pair`` driven by ``params``.

    Args:
        pair: Recorded pair.
        params: IDM parameters.
        reaction_time_s: The follower applies the acceleration of its state this long ago.
    """
    return simulate_gaps(pair, _sim_vector(params, reaction_time_s))


def _sim_vector(params: IDMParams, reaction_time_s: float = 0.0) -> np.ndarray:
    return np.append(params_to_vector(params), float(reaction_time_s))


def spacing_rmspe(
    simulated_gap_m: np.ndarray | Sequence[np.ndarray],
    observed_gap_m: np.ndarray | Sequence[np.ndarray],
) -> float:
    """RMSPE of spacing, sqrt(sum((s_sim - s_obs)^2) / sum(s_obs^2)), pooled over arrays."""
    if isinstance(observed_gap_m, np.ndarray) and observed_gap_m.ndim == 1:
        simulated_gap_m, observed_gap_m = [simulated_gap_m], [observed_gap_m]
    num = sum(float(np.sum((np.asarray(s) - o) ** 2)) for s, o in zip(simulated_gap_m, observed_gap_m))
    den = sum(float(np.sum(np.asarray(o) ** 2)) for o in observed_gap_m)
    return float(np.sqrt(num / den))


# --------------------------------------------------------------------------- calibration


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
        if any(not (s > 0.0) for s in self.scale.values()):
            raise ValueError("ParameterPrior: every scale must be > 0")
        if not (self.weight >= 0.0):
            raise ValueError(f"ParameterPrior.weight={self.weight!r}; must be >= 0")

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
        limits = np.array([bounds[n] for n in names], dtype=float)
        if (limits[:, 0] >= limits[:, 1]).any():
            raise ValueError(f"IDMCalibrator: every bound needs low < high, got {bounds}")
        return names, limits, fixed

    def fit(self, pairs: CarFollowingPair | Sequence[CarFollowingPair]) -> IDMCalibrator:
        """Calibrate on ``pairs`` (jointly when several). Returns ``self``."""
        pairs = _as_pairs(pairs)
        names, limits, fixed = self._space()
        batch = _Batch.of(pairs)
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
            sse, _ = _run(batch, theta)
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
        sse, _ = _run(batch, theta[:, None])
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
        pairs = _as_pairs(pairs)
        sse, _ = _run(_Batch.of(pairs), _sim_vector(self.params_, self.reaction_time_s_)[:, None])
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


# --------------------------------------------------------------------------- baselines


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
    pairs = _as_pairs(pairs)
    batch = _Batch.of(pairs)
    base = params_to_vector(table1_params(1.0))
    lo, hi = bounds
    for _ in range(2):
        grid = np.linspace(lo, hi, n_grid)
        theta = np.repeat(base[:, None], n_grid, axis=1)
        theta[PARAM_NAMES.index("time_headway_s")] = grid
        sse, _ = _run(batch, theta)
        best = int(np.argmin(sse.sum(axis=0)))
        step = grid[1] - grid[0]
        lo, hi = max(bounds[0], grid[best] - step), min(bounds[1], grid[best] + step)
    params = table1_params(float(grid[best]))
    return params, float(np.sqrt(sse.sum(axis=0)[best] / batch.obs_sq.sum()))


# --------------------------------------------------------------------------- validation


@dataclass(frozen=True)
class ValidationResult:
    """One leave-one-out validation: calibrate on the driver's other pairs, test on one.

    Attributes:
        pair_id: Held-out pair.
        driver_id: Its driver.
        duration_s: Held-out pair duration [s].
        calibration_pair_ids: Pairs the parameters were fitted on.
        calibration_rmspe: RMSPE on the calibration pairs.
        validation_rmspe: RMSPE on the held-out pair.
        params: Fitted parameters.
        reaction_time_s: Fitted reaction time [s].
    """

    pair_id: str
    driver_id: str
    duration_s: float
    calibration_pair_ids: tuple[str, ...]
    calibration_rmspe: float
    validation_rmspe: float
    params: IDMParams = field(repr=False)
    reaction_time_s: float = 0.0


def group_by_driver(pairs: Sequence[CarFollowingPair]) -> dict[str, list[CarFollowingPair]]:
    """Pairs grouped by driver id, in input order."""
    groups: dict[str, list[CarFollowingPair]] = {}
    for pair in pairs:
        groups.setdefault(pair.driver_id, []).append(pair)
    return groups


def leave_one_out_tasks(
    pairs: Sequence[CarFollowingPair], *, min_duration_s: float = 15.0
) -> list[tuple[CarFollowingPair, list[CarFollowingPair]]]:
    """(held-out pair, calibration pairs) for every pair of at least ``min_duration_s``
    whose driver has other pairs."""
    tasks = []
    for group in group_by_driver(pairs).values():
        for held in group:
            others = [p for p in group if p is not held]
            if others and held.duration_s >= min_duration_s - 1e-9:
                tasks.append((held, others))
    return tasks


def validate(
    held_out: CarFollowingPair, calibration: Sequence[CarFollowingPair], calibrator: IDMCalibrator
) -> ValidationResult:
    """Fit ``calibrator`` on ``calibration`` and score it on ``held_out``."""
    calibrator.fit(calibration)
    return ValidationResult(
        pair_id=held_out.pair_id,
        driver_id=held_out.driver_id,
        duration_s=held_out.duration_s,
        calibration_pair_ids=tuple(p.pair_id for p in calibration),
        calibration_rmspe=calibrator.rmspe_,
        validation_rmspe=calibrator.rmspe(held_out),
        params=calibrator.params_,
        reaction_time_s=calibrator.reaction_time_s_,
    )


def leave_one_out(
    pairs: Sequence[CarFollowingPair],
    *,
    min_duration_s: float = 15.0,
    calibrator: IDMCalibrator | None = None,
) -> list[ValidationResult]:
    """Leave-one-pair-out validation within each driver (serial; see the CLI for workers)."""
    calibrator = calibrator if calibrator is not None else IDMCalibrator()
    return [
        validate(held, others, calibrator)
        for held, others in leave_one_out_tasks(pairs, min_duration_s=min_duration_s)
    ]
