"""Closed-loop simulation of recorded car-following pairs under the IDM, and its error.

The follower starts from its recorded position and speed, the recorded leader drives it,
and its acceleration is the pilot's own :func:`controllers.idm.idm_acceleration_array`,
applied with an optional reaction time and integrated by the ballistic scheme. One numpy
pass per sample simulates every pair of a fit for every parameter set of a
differential-evolution generation at once. :func:`spacing_rmspe` is the objective of the
calibration (:mod:`personalization.idm_calibration`); the model is described in
``docs/car-following-calibration.md``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from controllers.idm import IDMParams, idm_acceleration_array
from hwp_env.checks import check_scalar
from personalization.car_following import CarFollowingPair

__all__ = [
    "PARAM_NAMES",
    "SIM_NAMES",
    "PairBatch",
    "as_pairs",
    "params_from_vector",
    "params_to_vector",
    "simulate_gap",
    "simulate_batch",
    "simulate_gaps",
    "simulation_vector",
    "spacing_rmspe",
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


def params_to_vector(params: IDMParams) -> np.ndarray:
    """``IDMParams`` -> vector in :data:`PARAM_NAMES` order."""
    return np.array([getattr(params, name) for name in PARAM_NAMES], dtype=float)


def params_from_vector(vector: Sequence[float] | np.ndarray) -> IDMParams:
    """Vector in :data:`PARAM_NAMES` order -> ``IDMParams``."""
    return IDMParams(**{name: float(value) for name, value in zip(PARAM_NAMES, vector)})


@dataclass(frozen=True)
class PairBatch:
    """Pairs padded to one length: time along axis 0, pair along axis 1, a trailing axis
    of length 1 that broadcasts against the parameter sets."""

    lead_rear_m: np.ndarray  # (n, P, 1) leader position - vehicle length
    leader_speed_mps: np.ndarray  # (n, P, 1)
    dt_s: np.ndarray  # (n - 1, P, 1), 0 past a pair's end so its state freezes
    offset_m: np.ndarray  # (n, P, 1) leader position - length - observed gap
    valid: np.ndarray  # (n, P, 1) weight of each sample's squared error (0 past a pair's end)
    padded: bool  # whether any pair is shorter than the batch or samples are weighted
    x0_m: np.ndarray  # (P, 1)
    v0_mps: np.ndarray  # (P, 1)
    obs_sq: np.ndarray  # (P,) sum of squared observed gaps
    time_s: np.ndarray  # (n, P) time since each pair's start, padded strictly increasing
    uniform_dt_s: np.ndarray | None  # (P,) each pair's constant step, None if any varies

    @classmethod
    def of(cls, pairs: Sequence[CarFollowingPair],
           sample_weight: Sequence[np.ndarray] | None = None) -> PairBatch:
        """Stack ``pairs``; ``sample_weight`` (one array per pair) weighs each sample's
        squared error (a block bootstrap's multiplicities), default 1."""
        n = max(p.n_samples for p in pairs)
        if sample_weight is not None and [len(w) for w in sample_weight] != [p.n_samples for p in pairs]:
            raise ValueError("sample_weight needs one array per pair, as long as the pair")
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
            valid[:m, j, 0] = 1.0 if sample_weight is None else sample_weight[j]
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
            padded=len({p.n_samples for p in pairs}) > 1 or sample_weight is not None,
            x0_m=np.array([[p.follower_position_m[0]] for p in pairs]),
            v0_mps=np.array([[p.follower_speed_mps[0]] for p in pairs]),
            obs_sq=np.array([float(np.sum(valid[: p.n_samples, j, 0] * p.gap_m**2)) for j, p in enumerate(pairs)]),
            time_s=time,
            uniform_dt_s=uniform,
        )


def _delay_reader(batch: PairBatch, tau: np.ndarray, n_sets: int) -> Callable[[int, np.ndarray], np.ndarray]:
    """The reaction time of :func:`simulate_batch`: ``read(k, accel)`` stores the IDM acceleration of
    step ``k`` and returns the one of ``t_k - tau``, linearly interpolated between samples
    (the initial state's before ``t_0 + tau``)."""
    n, n_pairs, _ = batch.valid.shape
    history = np.empty((n, n_pairs, n_sets))
    history_flat = history.reshape(-1)
    step = n_pairs * n_sets
    flat_js = np.arange(step).reshape(n_pairs, n_sets)
    if batch.uniform_dt_s is not None:
        # Constant steps: t - tau is k - L samples back, L = tau / dt, so the
        # interpolation weight is the same at every step and the index moves by one;
        # both indices of every step are tabulated once, outside the time loop.
        lag = tau[None, :] / batch.uniform_dt_s[:, None]
        back = np.floor(-lag)
        weight = -lag - back
        keep_weight = 1.0 - weight
        at_k = (np.arange(n) * step)[:, None, None]
        i0 = back.astype(np.intp) * step + flat_js + at_k
        i1 = np.maximum(np.minimum(i0 + step, at_k + flat_js), flat_js)
        i0 = np.maximum(i0, flat_js)

        def read_uniform(k: int, accel: np.ndarray) -> np.ndarray:
            history[k] = accel
            return history_flat.take(i0[k]) * keep_weight + history_flat.take(i1[k]) * weight

        return read_uniform
    # Pairs laid end to end on one increasing time axis, so that one np.interp
    # maps t - tau of every (pair, set) to a fractional index of its own pair.
    span = float(batch.time_s[-1].max()) + float(tau.max()) + 1.0
    shift = span * np.arange(n_pairs)
    axis_t = (batch.time_s + shift).T.ravel()
    axis_i = np.arange(n * n_pairs, dtype=float)
    base_i = (n * np.arange(n_pairs))[:, None]
    wanted = shift[:, None] - tau[None, :]

    def read_general(k: int, accel: np.ndarray) -> np.ndarray:
        history[k] = accel
        q = np.interp(batch.time_s[k][:, None] + wanted, axis_t, axis_i) - base_i
        np.clip(q, 0.0, k, out=q)
        i0 = q.astype(np.intp)
        w = q - i0
        i1 = np.minimum(i0 + 1, k) * step + flat_js
        i0 = i0 * step + flat_js
        return history_flat[i0] * (1.0 - w) + history_flat[i1] * w

    return read_general


def simulate_batch(batch: PairBatch, theta: np.ndarray, keep: bool = False) -> tuple[np.ndarray, np.ndarray]:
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
    delayed = None
    if tau.max() > 0.0:
        check_scalar(float(tau.min()), "reaction_time_s", min_val=0.0, unit="s")
        delayed = _delay_reader(batch, tau, n_sets)
    # Where every set shares delta = 4 or s1 = 0, a Python float takes the IDM's scalar
    # shortcuts (two squarings, no square root), which give the array path's values exactly.
    if not (theta[6] != 4.0).any():
        delta = 4.0
    if not theta[5].any():
        s1 = 0.0
    # Positions of every step are kept, so that the errors are taken after the loop in a
    # few whole-array passes; the loop is the whole cost of a calibration, hence the terse
    # in-place arithmetic.
    x_all = np.empty((n, n_pairs, n_sets))
    x = x_all[0]
    x[...] = batch.x0_m
    v = np.repeat(batch.v0_mps, n_sets, axis=1)
    rear, lead_v, dts = batch.lead_rear_m, batch.leader_speed_mps, batch.dt_s
    for k in range(n - 1):
        accel = idm_acceleration_array(v, rear[k] - x, v - lead_v[k], v0, t_h, a, b, delta, s0, s1)
        if delayed is not None:
            accel = delayed(k, accel)
        dt = dts[k]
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
        x = np.add(x, dx, out=x_all[k + 1])
        v = v_next
    err = batch.offset_m[1:] - x_all[1:]
    err *= err
    if batch.padded:
        err *= batch.valid[1:]
    # accumulate adds the steps in time order, as the running sum did (a plain sum may add
    # pairwise, which rounds differently); a pair has at least two samples, so n > 1.
    sse = np.add.accumulate(err, axis=0)[-1]
    gaps = batch.lead_rear_m - x_all if keep else np.empty(0)
    return sse, gaps


def as_pairs(pairs: CarFollowingPair | Sequence[CarFollowingPair]) -> list[CarFollowingPair]:
    """``pairs`` as a non-empty list (one pair becomes a list of one)."""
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
    _, gaps = simulate_batch(PairBatch.of([pair]), theta[:, None] if flat else theta, keep=True)
    gaps = gaps[: pair.n_samples, 0, :]
    return gaps[:, 0] if flat else gaps


def simulate_gap(pair: CarFollowingPair, params: IDMParams, reaction_time_s: float = 0.0) -> np.ndarray:
    """Simulated net gap [m] of the follower of ``pair`` driven by ``params``.

    Args:
        pair: Recorded pair.
        params: IDM parameters.
        reaction_time_s: The follower applies the acceleration of its state this long ago.
    """
    return simulate_gaps(pair, simulation_vector(params, reaction_time_s))


def simulation_vector(params: IDMParams, reaction_time_s: float = 0.0) -> np.ndarray:
    """One column of a simulation parameter array (:data:`SIM_NAMES`)."""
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
