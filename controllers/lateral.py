"""Leader-aware lane-keeping reference (paper Eq. 5 and 6, Fig. 8).

``y_e(k) = y_e(k-1) + alpha * dy_l(k - d)``, ``d = round(tau / Ts)``, clipped at the safe
boundaries without wind-up: :func:`lateral_reference_trajectory` (closed form, many
(alpha, tau) at once, for the fits) and :class:`LateralReference` (online, for the pilot
and the human model). :data:`ALPHA_RANGE` and :data:`TAU_RANGE_S` are the one definition
of the parameters' ranges. Derivation: ``docs/pilot.md``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from hwp_env.checks import check_scalar, check_scalars
from hwp_env.errors import ConfigError, DataFormatError

ALPHA_RANGE = (-1.0, 1.0)
"""Allowed sensitivity alpha [-]; negative values mirror the leader."""

TAU_RANGE_S = (0.0, 2.0)
"""Allowed response delay tau [s] (the paper's (0, 2], plus 0 for "no delay")."""


def safe_lateral_bound_m(
    lane_width_m: float, vehicle_width_m: float, margin_m: float = 0.2
) -> float:
    """Largest lateral offset of the vehicle centre that keeps its body inside the safe boundaries.

    ``lane_width / 2 - margin - vehicle_width / 2`` (Fig. 8: 3.75 m lane, 2.1 m car and 0.2 m
    margin give 0.625 m).

    Args:
        lane_width_m: Lane width [m], > 0.
        vehicle_width_m: Ego vehicle width [m], > 0.
        margin_m: Distance of the safe boundary inside the lane marking [m], >= 0.

    Returns:
        Bound on ``|y_e|`` [m], > 0.

    Raises:
        ConfigError: An input is out of range or the vehicle does not fit between the safe
            boundaries.
    """
    lane = check_scalar(lane_width_m, "lane_width_m", min_val=0.0, include_boundaries="neither", unit="m")
    width = check_scalar(vehicle_width_m, "vehicle_width_m", min_val=0.0, include_boundaries="neither", unit="m")
    margin = check_scalar(margin_m, "margin_m", min_val=0.0, unit="m")
    bound = lane / 2.0 - margin - width / 2.0
    if bound <= 0.0:
        raise ConfigError(
            f"vehicle does not fit: lane_width_m = {lane} m leaves no room for "
            f"vehicle_width_m = {width} m with margin_m = {margin} m on each side "
            f"(need lane_width_m > {width + 2.0 * margin} m)"
        )
    return bound


def delay_samples(tau_s: ArrayLike, sample_time_s: float) -> np.ndarray:
    """Eq. 6: ``d = round(tau / Ts)``, rounding halves up.

    The small tolerance makes values such as ``1.03 / 0.02 = 51.5`` (or 51.4999... in
    floating point) round to 52 reliably.

    Args:
        tau_s: Response delay(s) [s], >= 0.
        sample_time_s: Sample time Ts [s], > 0.

    Returns:
        Integer delay(s) [samples], same shape as ``tau_s``.
    """
    return np.floor(np.asarray(tau_s, dtype=float) / sample_time_s + 0.5 + 1e-9).astype(np.int64)


def _check_alpha_tau(alpha: ArrayLike, tau_s: ArrayLike) -> None:
    check_scalars(alpha, "alpha", min_val=ALPHA_RANGE[0], max_val=ALPHA_RANGE[1], unit="(dimensionless)")
    check_scalars(tau_s, "tau_s", min_val=TAU_RANGE_S[0], max_val=TAU_RANGE_S[1], unit="s")


def _positive(value: float, name: str, unit: str) -> float:
    return check_scalar(value, name, min_val=0.0, include_boundaries="neither", unit=unit)


def lateral_reference_trajectory(
    leader_offset_m: ArrayLike,
    alpha: ArrayLike,
    tau_s: ArrayLike,
    *,
    sample_time_s: float = 0.02,
    initial_offset_m: float = 0.0,
    bound_m: float | None = None,
) -> np.ndarray:
    """Eq. 5 over a whole recording, for one or many (alpha, tau) pairs at once.

    Closed form of the recursion (see the module docstring), vectorised with one fancy
    index per row; used by the personalization grid fit.

    Args:
        leader_offset_m: Leader's lateral offset in its lane per sample [m], shape (n,).
        alpha: Sensitivity [-] in [-1, 1], scalar or shape (m,).
        tau_s: Response delay [s] in [0, 2], scalar or shape (m,); broadcast with alpha.
        sample_time_s: Sample time Ts [s].
        initial_offset_m: Reference at the first sample, y_e(0) [m].
        bound_m: Safe bound on ``|y_e|`` [m], > 0; ``None`` disables clipping.

    Returns:
        Desired ego offsets [m]: shape (n,) when alpha and tau are scalars, else (m, n).

    Raises:
        DataFormatError: ``leader_offset_m`` is not a finite 1-D array.
        ConfigError: A parameter is out of range or alpha and tau do not broadcast to 1-D.
    """
    leader = np.asarray(leader_offset_m, dtype=float)
    if leader.ndim != 1:
        raise DataFormatError(
            f"leader_offset_m must be a 1-D array of offsets per sample, got shape {leader.shape}"
        )
    if not np.all(np.isfinite(leader)):
        raise DataFormatError("leader_offset_m contains NaN or inf values")
    sample_time = _positive(sample_time_s, "sample_time_s", "s")
    initial = check_scalar(initial_offset_m, "initial_offset_m")
    alphas = np.asarray(alpha, dtype=float)
    taus = np.asarray(tau_s, dtype=float)
    scalar = alphas.ndim == 0 and taus.ndim == 0
    try:
        alphas, taus = np.broadcast_arrays(np.atleast_1d(alphas), np.atleast_1d(taus))
    except ValueError as exc:
        raise ConfigError(
            f"alpha (shape {np.shape(alpha)}) and tau_s (shape {np.shape(tau_s)}) "
            "do not broadcast together"
        ) from exc
    if alphas.ndim != 1:
        raise ConfigError(
            f"alpha and tau_s must be scalars or 1-D arrays, got shape {alphas.shape}"
        )
    _check_alpha_tau(alphas, taus)
    if bound_m is not None:
        bound = _positive(bound_m, "bound_m", "m")

    n = leader.shape[0]
    delays = delay_samples(taus, sample_time)
    if n == 0:
        out = np.empty((alphas.shape[0], 0))
    else:
        index = np.maximum(np.arange(n)[None, :] - delays[:, None], 0)
        out = initial + alphas[:, None] * (leader[index] - leader[0])
        if bound_m is not None:
            np.clip(out, -bound, bound, out=out)
    return out[0] if scalar else out


#: The return to the centre-line snaps to 0 below this offset [m].
_RETURN_SNAP_M = 1e-4


class LateralReference:
    """Online Eq. 5: the desired lateral offset y_e(k), one :meth:`update` per sample.

    While one leader is present and settled, the outputs are exactly those of
    :func:`lateral_reference_trajectory` on the same samples (the delay uses a ring buffer
    of the leader's offsets). Without a leader (``None``), or while the leader is not
    settled (merging in or leaving the lane), the reference ignores the leader and moves
    back towards the centre-line at no more than ``return_speed_mps`` (and, by default, with at
    most ``return_accel_mps2`` of lateral acceleration). When a leader is
    settled again a fresh history starts: the accumulator restarts from the current
    reference value and the leader's baseline is its offset at that first settled sample.

    Args:
        alpha: Sensitivity [-] in [-1, 1]; negative mirrors the leader.
        tau_s: Response delay [s] in [0, 2].
        sample_time_s: Sample time Ts [s], > 0 (the paper's 50 Hz gives 0.02 s).
        bound_m: Safe bound on ``|y_e|`` [m], > 0 (see :func:`safe_lateral_bound_m`).
        return_speed_mps: Largest lateral speed when returning to the centre [m/s], > 0.
        return_accel_mps2: Largest lateral acceleration of the return [m/s^2], > 0, so the
            return starts and ends smoothly (an exponential approach, time constant
            ``2 * return_speed_mps / return_accel_mps2``, capped at ``return_speed_mps``);
            ``None`` returns at a constant ``return_speed_mps`` from the first sample.
        initial_offset_m: Reference after :meth:`reset` [m] (clipped to the bound).

    Raises:
        ConfigError: A parameter is out of range (the message names it).
    """

    def __init__(
        self,
        alpha: float,
        tau_s: float,
        sample_time_s: float = 0.02,
        *,
        bound_m: float = 0.625,
        return_speed_mps: float = 0.3,
        return_accel_mps2: float | None = 0.5,
        initial_offset_m: float = 0.0,
    ) -> None:
        self._alpha = check_scalar(alpha, "alpha", min_val=ALPHA_RANGE[0], max_val=ALPHA_RANGE[1],
                                   unit="(dimensionless)")
        self._tau_s = check_scalar(tau_s, "tau_s", min_val=TAU_RANGE_S[0], max_val=TAU_RANGE_S[1], unit="s")
        self._sample_time_s = _positive(sample_time_s, "sample_time_s", "s")
        self._bound_m = _positive(bound_m, "bound_m", "m")
        self._return_speed_mps = _positive(return_speed_mps, "return_speed_mps", "m/s")
        if return_accel_mps2 is not None:
            return_accel_mps2 = _positive(return_accel_mps2, "return_accel_mps2", "m/s^2 (or None)")
        self._return_accel_mps2 = return_accel_mps2
        self._initial_offset_m = check_scalar(initial_offset_m, "initial_offset_m")
        self._delay = int(delay_samples(self._tau_s, self._sample_time_s))
        self._buffer = np.zeros(self._delay + 1)
        self.reset()

    # Read-only parameters.
    @property
    def alpha(self) -> float:
        """Sensitivity alpha [-]."""
        return self._alpha

    @property
    def tau_s(self) -> float:
        """Response delay tau [s]."""
        return self._tau_s

    @property
    def sample_time_s(self) -> float:
        """Sample time Ts [s]."""
        return self._sample_time_s

    @property
    def bound_m(self) -> float:
        """Safe bound on the reference [m]."""
        return self._bound_m

    @property
    def return_speed_mps(self) -> float:
        """Largest lateral speed when returning to the centre [m/s]."""
        return self._return_speed_mps

    @property
    def delay_samples(self) -> int:
        """Delay d = round(tau / Ts) [samples]."""
        return self._delay

    @property
    def offset_m(self) -> float:
        """Current reference y_e(k) [m] (the value returned by the last update)."""
        return self._offset_m

    @property
    def lateral_speed_mps(self) -> float:
        """Change of the reference over the last sample divided by Ts [m/s]; 0 after reset."""
        return self._lateral_speed_mps

    @property
    def tracking(self) -> bool:
        """Whether a settled leader is currently being followed."""
        return self._tracking

    def reset(self) -> None:
        """Forgets the leader's history and returns the reference to ``initial_offset_m``."""
        self._offset_m = min(max(self._initial_offset_m, -self._bound_m), self._bound_m)
        self._start_m = self._initial_offset_m
        self._lateral_speed_mps = 0.0
        self._tracking = False
        self._count = 0
        self._baseline_m = 0.0
        self._first_update = True

    def _return_step(self, previous: float) -> float:
        """One sample of the return to the centre-line (speed- and acceleration-limited)."""
        dt, v_max = self._sample_time_s, self._return_speed_mps
        if self._return_accel_mps2 is None:
            step = v_max * dt
            return previous - math.copysign(min(abs(previous), step), previous)
        if abs(previous) < _RETURN_SNAP_M:
            return 0.0
        a_max = self._return_accel_mps2
        # An exponential approach (time constant 2 v_max / a_max, so its own deceleration
        # stays below a_max/2) capped at v_max, entered with at most a_max: smooth at both
        # ends, no overshoot of the centre-line.
        desired = -previous * a_max / (2.0 * v_max)
        desired = min(max(desired, -v_max), v_max)
        speed = min(max(self._lateral_speed_mps, -v_max), v_max)
        speed += min(max(desired - speed, -a_max * dt), a_max * dt)
        offset = previous + speed * dt
        if offset * previous <= 0.0:
            return 0.0
        return min(max(offset, -self._bound_m), self._bound_m)

    def update(self, leader_offset_m: float | None, leader_settled: bool = True) -> float:
        """Advances one sample.

        Args:
            leader_offset_m: Leader's lateral offset in its lane [m], ``None`` if there is
                no leader.
            leader_settled: ``False`` while the leader is merging in or leaving the lane.

        Returns:
            The desired lateral offset y_e(k) [m], within ``[-bound_m, bound_m]``.

        Raises:
            DataFormatError: ``leader_offset_m`` is NaN or inf.
        """
        previous = self._offset_m
        if leader_offset_m is not None and leader_settled:
            leader = float(leader_offset_m)
            if not math.isfinite(leader):
                raise DataFormatError(f"leader_offset_m = {leader} must be finite")
            if not self._tracking:
                # Fresh history. The very first sample after reset starts from the
                # unclipped initial offset, so online and batch agree exactly.
                self._start_m = self._initial_offset_m if self._first_update else previous
                self._baseline_m = leader
                self._count = 0
                self._tracking = True
            size = self._delay + 1
            self._buffer[self._count % size] = leader
            delayed_index = self._count - self._delay
            delayed = (
                self._buffer[delayed_index % size] if delayed_index >= 0 else self._baseline_m
            )
            self._count += 1
            unclipped = self._start_m + self._alpha * (delayed - self._baseline_m)
            offset = min(max(unclipped, -self._bound_m), self._bound_m)
        else:
            if leader_offset_m is not None and not math.isfinite(float(leader_offset_m)):
                raise DataFormatError(f"leader_offset_m = {leader_offset_m} must be finite")
            self._tracking = False
            offset = self._return_step(previous)
        self._first_update = False
        self._offset_m = offset
        self._lateral_speed_mps = (offset - previous) / self._sample_time_s
        return offset
