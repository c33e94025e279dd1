from __future__ import annotations

import numpy as np
import pytest

from controllers.gaze import (
    GAZE_AOIS,
    GazeParams,
    aoi_proportions,
    gaze_sequence,
    transition_matrix,
    visit_shares,
)
from hwp_env.errors import ConfigError

FOLLOWING = (0.13, 0.53, 0.25, 0.09)
FREE = (0.13, 0.38, 0.40, 0.09)


def _stationary(matrix: np.ndarray) -> np.ndarray:
    values, vectors = np.linalg.eig(matrix.T)
    vector = np.real(vectors[:, np.argmin(np.abs(values - 1.0))])
    return vector / vector.sum()


@pytest.mark.parametrize("share", [(0.25, 0.25, 0.25, 0.25), (0.1, 0.45, 0.3, 0.15), (0.05, 0.48, 0.4, 0.07),
                                   (0.3, 0.3, 0.3, 0.1)])
def test_transition_matrix_has_the_target_stationary_distribution(share) -> None:
    matrix = transition_matrix(share)
    np.testing.assert_allclose(np.diag(matrix), 0.0)
    np.testing.assert_allclose(matrix.sum(axis=1), 1.0)
    np.testing.assert_allclose(_stationary(matrix), share, atol=1e-9)


def test_sequence_is_25_hz_seeded_and_typed() -> None:
    params = GazeParams(FOLLOWING, FREE)
    t1, a1 = gaze_sequence(params, "following", 10.0, np.random.default_rng(3))
    t2, a2 = gaze_sequence(params, "following", 10.0, np.random.default_rng(3))
    _, a3 = gaze_sequence(params, "following", 10.0, np.random.default_rng(4))
    assert t1.dtype == np.float64 and a1.dtype == np.int16
    assert t1.size == 251 and t1[0] == 0.0 and t1[-1] == pytest.approx(10.0)
    np.testing.assert_allclose(np.diff(t1), 0.04)
    np.testing.assert_array_equal(a1, a2)
    assert not np.array_equal(a1, a3)
    assert set(np.unique(a1)) <= set(range(len(GAZE_AOIS)))


@pytest.mark.parametrize("scenario, target", [("following", FOLLOWING), ("free", FREE)])
def test_long_run_proportions_and_dwell_times(scenario, target) -> None:
    params = GazeParams(FOLLOWING, FREE)
    _, aoi = gaze_sequence(params, scenario, 20_000.0, np.random.default_rng(0))
    np.testing.assert_allclose(aoi_proportions(aoi), target, atol=0.01)
    # Mean dwell per AOI from the runs of equal samples (25 Hz quantisation: +-0.04 s).
    change = np.flatnonzero(np.diff(aoi)) + 1
    starts = np.r_[0, change]
    lengths = np.diff(np.r_[starts, aoi.size]) / 25.0
    for code, mean in enumerate(params.mean_dwell_s):
        dwell = lengths[aoi[starts] == code][1:-1]
        assert dwell.mean() == pytest.approx(mean, rel=0.08)
    # No AOI follows itself: a glance ends with a change of AOI.
    assert np.all(aoi[starts[1:]] != aoi[starts[1:] - 1])


def test_visit_shares_weight_by_inverse_dwell() -> None:
    np.testing.assert_allclose(visit_shares((0.5, 0.5), (2.0, 1.0)), (1 / 3, 2 / 3))


def test_round_trip() -> None:
    params = GazeParams(FOLLOWING, FREE, dwell_cv=0.5)
    assert GazeParams.from_dict(params.to_dict()) == params


@pytest.mark.parametrize("kwargs, match", [
    ({"following_proportions": (0.5, 0.5)}, r"following_proportions = \(0.5, 0.5\) must have 4 entries"),
    ({"free_proportions": (0.2, 0.2, 0.2, 0.2)}, r"free_proportions = .* sums to 0.8; .* must sum to 1"),
    ({"free_proportions": (0.0, 0.5, 0.4, 0.1)}, r"free_proportions\['panel'\] is below 0.001"),
    ({"following_proportions": (0.05, 0.8, 0.1, 0.05)},
     r"following_proportions\['front'\] = 0.800 needs .* raise mean_dwell_s\['front'\]"),
    ({"mean_dwell_s": (0.8, -1.0, 1.0, 0.5)}, r"mean_dwell_s\['front'\] = -1.0 is out of range \(0, inf\)"),
    ({"dwell_cv": 0.0}, r"dwell_cv = 0.0 is out of range \(0, 2\]"),
])
def test_params_errors(kwargs, match) -> None:
    base = {"following_proportions": FOLLOWING, "free_proportions": FREE}
    with pytest.raises(ConfigError, match=match):
        GazeParams(**{**base, **kwargs})


def test_sequence_errors() -> None:
    params = GazeParams(FOLLOWING, FREE)
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError, match=r"scenario = 'city' is not one of \('following', 'free'\)"):
        gaze_sequence(params, "city", 1.0, rng)
    with pytest.raises(ConfigError, match=r"duration_s = -1.0 is out of range"):
        gaze_sequence(params, "free", -1.0, rng)
    with pytest.raises(ConfigError, match=r"unknown gaze parameter 'cv'"):
        GazeParams.from_dict({**params.to_dict(), "cv": 1})
