"""LateralReferenceBatch: each copy equals a LateralReference on the same samples, exactly."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.lateral import LateralReference
from controllers.lateral_batch import LateralReferenceBatch
from hwp_env.errors import ConfigError, DataFormatError


def _samples(rng: np.random.Generator, n: int, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Leader offsets (NaN: no leader), settled flags and which copies sample, in episodes of runs."""
    offset = np.cumsum(rng.normal(0.0, 0.02, (steps, n)), axis=0)
    absent = np.repeat(rng.random((steps // 25 + 1, n)) < 0.2, 25, axis=0)[:steps]
    offset[absent] = np.nan
    settled = np.repeat(rng.random((steps // 40 + 1, n)) < 0.8, 40, axis=0)[:steps]
    take = rng.random((steps, n)) < 0.9
    return offset, settled, take


@pytest.mark.parametrize("kwargs", [
    dict(alpha=0.8, tau_s=0.5, sample_time_s=0.02, bound_m=0.3),
    dict(alpha=-0.6, tau_s=0.0, sample_time_s=0.02, bound_m=0.625, return_accel_mps2=None),
    dict(alpha=1.0, tau_s=1.3, sample_time_s=0.1, bound_m=0.2, initial_offset_m=0.5),
])
def test_each_copy_equals_the_scalar_reference_exactly(kwargs):
    n, steps = 6, 1500
    offset, settled, take = _samples(np.random.default_rng(3), n, steps)
    batch = LateralReferenceBatch(n, **kwargs)
    singles = [LateralReference(**kwargs) for _ in range(n)]
    for t in range(steps):
        if t == 700:  # an episode restart of two copies
            batch.reset([1, 4])
            singles[1].reset(), singles[4].reset()
        out = batch.update(offset[t], settled[t], rows=take[t])
        for k, ref in enumerate(singles):
            if take[t, k]:
                leader = None if np.isnan(offset[t, k]) else float(offset[t, k])
                ref.update(leader, bool(settled[t, k]))
            assert out[k] == ref.offset_m
            assert batch.lateral_speed_mps[k] == ref.lateral_speed_mps
            assert batch.tracking[k] == ref.tracking


def test_parameters_are_checked_by_the_scalar_law_and_inf_is_refused():
    with pytest.raises(ConfigError, match="alpha"):
        LateralReferenceBatch(2, alpha=1.5, tau_s=0.5)
    batch = LateralReferenceBatch(2, alpha=0.5, tau_s=0.5)
    with pytest.raises(DataFormatError, match="leader_offset_m must be finite or NaN"):
        batch.update(np.array([0.1, np.inf]), np.array([True, True]))
