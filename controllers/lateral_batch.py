"""Online Eq. 5 for many copies at once: :class:`LateralReference` over arrays.

The batched training simulator (``experiments.rl.batched``) needs the driver's preferred
offset in every copy at every 50 Hz frame; one :class:`LateralReference` per copy would cost
a Python call per copy and frame. :class:`LateralReferenceBatch` holds the same state as
arrays and does the same float operations in the same order, so copy ``k`` returns exactly
what a :class:`LateralReference` with the same parameters returns on the same samples
(``tests/controllers/test_lateral_batch.py`` holds them together).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from controllers.lateral import _RETURN_SNAP_M, LateralReference
from hwp_env.errors import DataFormatError

__all__ = ["LateralReferenceBatch"]


class LateralReferenceBatch:
    """``n`` copies of one :class:`LateralReference` (the same alpha, tau, bound, return law).

    Args:
        n: number of copies.
        *args, **kwargs: the parameters of :class:`LateralReference` (checked by it).
    """

    def __init__(self, n: int, *args, **kwargs) -> None:
        law = LateralReference(*args, **kwargs)  # validates and holds the parameters
        self.n = int(n)
        self._alpha, self._bound = law.alpha, law.bound_m
        self._dt, self._v_max = law.sample_time_s, law.return_speed_mps
        self._a_max = law._return_accel_mps2
        self._initial = law._initial_offset_m
        self._delay = law.delay_samples
        self._buffer = np.zeros((self.n, self._delay + 1))
        self.offset_m = np.zeros(self.n)
        self.lateral_speed_mps = np.zeros(self.n)
        self._start = np.zeros(self.n)
        self._baseline = np.zeros(self.n)
        self._count = np.zeros(self.n, dtype=np.int64)
        self.tracking = np.zeros(self.n, dtype=bool)
        self._first = np.ones(self.n, dtype=bool)
        self.reset()

    def reset(self, rows: ArrayLike | None = None) -> None:
        """:meth:`LateralReference.reset` of the copies in ``rows`` (default: all)."""
        rows = slice(None) if rows is None else np.asarray(rows)
        self.offset_m[rows] = min(max(self._initial, -self._bound), self._bound)
        self._start[rows] = self._initial
        self.lateral_speed_mps[rows] = 0.0
        self.tracking[rows] = False
        self._count[rows] = 0  # the delay buffer is not cleared: no slot is read before it is rewritten
        self._baseline[rows] = 0.0
        self._first[rows] = True

    def _return_step(self, previous: np.ndarray, speed: np.ndarray) -> np.ndarray:
        dt, v_max, a_max = self._dt, self._v_max, self._a_max
        if a_max is None:
            return previous - np.copysign(np.minimum(np.abs(previous), v_max * dt), previous)
        desired = np.minimum(np.maximum(-previous * a_max / (2.0 * v_max), -v_max), v_max)
        speed = np.minimum(np.maximum(speed, -v_max), v_max)
        speed = speed + np.minimum(np.maximum(desired - speed, -a_max * dt), a_max * dt)
        offset = previous + speed * dt
        offset = np.minimum(np.maximum(offset, -self._bound), self._bound)
        return np.where((np.abs(previous) < _RETURN_SNAP_M) | (offset * previous <= 0.0), 0.0, offset)

    def update(self, leader_offset_m: np.ndarray, leader_settled: np.ndarray,
               rows: np.ndarray | None = None) -> np.ndarray:
        """One sample of the copies in ``rows`` (default: all); returns every copy's offset.

        Args:
            leader_offset_m: ``(n,)`` leader offsets [m], NaN where there is no leader.
            leader_settled: ``(n,)`` bool, the leader is settled (ignored where NaN).
            rows: a bool mask or indices of the copies that take the sample.
        """
        offset_in = np.asarray(leader_offset_m, dtype=float)
        if np.isinf(offset_in).any():
            raise DataFormatError("leader_offset_m must be finite or NaN (no leader)")
        take = np.ones(self.n, dtype=bool) if rows is None else np.zeros(self.n, dtype=bool)
        if rows is not None:
            take[rows] = True
        previous = self.offset_m
        follow = take & ~np.isnan(offset_in) & np.asarray(leader_settled, dtype=bool)
        back = take & ~follow
        new = previous.copy()
        fresh = follow & ~self.tracking
        if fresh.any():
            self._start[fresh] = np.where(self._first[fresh], self._initial, previous[fresh])
            self._baseline[fresh] = offset_in[fresh]
            self._count[fresh] = 0
            self.tracking[fresh] = True
        if follow.any():
            idx = np.flatnonzero(follow)
            size = self._delay + 1
            count = self._count[idx]
            self._buffer[idx, count % size] = offset_in[idx]
            delayed_index = count - self._delay
            delayed = np.where(delayed_index >= 0, self._buffer[idx, delayed_index % size], self._baseline[idx])
            self._count[idx] = count + 1
            unclipped = self._start[idx] + self._alpha * (delayed - self._baseline[idx])
            new[idx] = np.minimum(np.maximum(unclipped, -self._bound), self._bound)
        if back.any():
            self.tracking[back] = False
            new[back] = self._return_step(previous[back], self.lateral_speed_mps[back])
        self._first[take] = False
        speed = (new - previous) / self._dt
        self.lateral_speed_mps = np.where(take, speed, self.lateral_speed_mps)
        self.offset_m = new
        return new
