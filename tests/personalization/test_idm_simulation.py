"""Closed-loop IDM simulation with a reaction time, and the spacing RMSPE."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controllers.idm import IDMParams, equilibrium_gap_m
from personalization.car_following import CarFollowingPair, load_pair
from personalization.idm_calibration import table1_params
from personalization.idm_simulation import (
    PairBatch,
    simulate_batch,
    params_to_vector,
    simulate_gap,
    simulate_gaps,
    spacing_rmspe,
)

DATA = Path(__file__).resolve().parents[1] / "data" / "fhwa"
TRUTH = IDMParams(
    desired_speed_mps=33.0,
    time_headway_s=1.2,
    max_accel_mps2=1.1,
    comfort_decel_mps2=1.8,
    accel_exponent=4.0,
    jam_distance_m=2.5,
    jam_distance_nonlinear_m=0.0,
)


def test_steady_state_gap_is_the_idm_equilibrium() -> None:
    n = 3000
    t = np.arange(n) * 0.1
    v = 25.0
    gap0 = 20.0
    pair = CarFollowingPair(
        pair_id="steady", driver_id="d", time_s=t,
        leader_position_m=100.0 + v * t, leader_speed_mps=np.full(n, v),
        follower_position_m=np.full(n, 100.0 - 5.0 - gap0), follower_speed_mps=np.full(n, v),
        gap_m=np.full(n, gap0),
    )
    gap = simulate_gap(pair, TRUTH)
    assert gap[-1] == pytest.approx(equilibrium_gap_m(v, TRUTH), rel=1e-3)


def test_vectorised_simulation_matches_single_runs() -> None:
    pair = load_pair(DATA / "run-20-veh-30-pair-2030.csv")
    sets = [TRUTH, table1_params(1.5), replace(TRUTH, jam_distance_nonlinear_m=3.0)]
    many = simulate_gaps(pair, np.stack([params_to_vector(p) for p in sets], axis=1))
    for j, params in enumerate(sets):
        np.testing.assert_allclose(many[:, j], simulate_gap(pair, params), rtol=1e-12)
    assert many[0, 0] == pytest.approx(pair.gap_m[0])


def test_rmspe_definition() -> None:
    obs = np.array([10.0, 20.0])
    assert spacing_rmspe(obs, obs) == 0.0
    assert spacing_rmspe(np.array([11.0, 22.0]), obs) == pytest.approx(0.1)
    pooled = spacing_rmspe([np.array([11.0]), np.array([20.0])], [np.array([10.0]), np.array([20.0])])
    assert pooled == pytest.approx(np.sqrt(1.0 / 500.0))


def test_zero_reaction_time_is_the_undelayed_simulation() -> None:
    pair = load_pair(DATA / "run-20-veh-30-pair-2030.csv")
    undelayed = simulate_gaps(pair, params_to_vector(TRUTH))
    np.testing.assert_allclose(simulate_gap(pair, TRUTH, 0.0), undelayed, rtol=0, atol=1e-12)
    # A delay shorter than one sample still changes the response.
    assert np.abs(simulate_gap(pair, TRUTH, 0.05) - undelayed).max() > 1e-4


def test_delay_on_uniform_and_variable_steps_agree() -> None:
    # The constant-step shortcut and the general interpolation are the same model.
    pair = load_pair(DATA / "run-20-veh-30-pair-2103.csv")
    theta = np.stack([np.append(params_to_vector(TRUTH), tau) for tau in (0.0, 0.03, 0.45, 1.3)], axis=1)
    batch = PairBatch.of([pair])
    assert batch.uniform_dt_s is not None
    _, uniform = simulate_batch(batch, theta, keep=True)
    _, general = simulate_batch(replace(batch, uniform_dt_s=None), theta, keep=True)
    np.testing.assert_allclose(uniform, general, rtol=0, atol=1e-9)


def test_delayed_follower_in_steady_state_keeps_the_equilibrium_gap() -> None:
    n = 2000
    t = np.arange(n) * 0.1
    v = 20.0
    gap0 = equilibrium_gap_m(v, TRUTH)
    pair = CarFollowingPair(
        pair_id="steady", driver_id="d", time_s=t,
        leader_position_m=100.0 + v * t, leader_speed_mps=np.full(n, v),
        follower_position_m=np.full(n, 100.0 - 5.0 - gap0), follower_speed_mps=np.full(n, v),
        gap_m=np.full(n, gap0),
    )
    np.testing.assert_allclose(simulate_gap(pair, TRUTH, 1.0), gap0, rtol=1e-6)


#: Weighted, delayed runs of two pairs: the squared-error sums of the step-by-step loop
#: before the errors moved out of it (hwp 5cf7f92), bit for bit. delta = 4 in every set,
#: so that no CPU-dependent ``np.power`` enters (only exactly rounded IEEE operations).
_GOLDEN_THETA = np.array([[33.0, 25.0, 40.0], [1.2, 0.8, 2.1], [1.1, 0.6, 2.5], [1.8, 1.2, 3.0],
                          [2.5, 1.0, 4.0], [0.0, 2.0, 4.5], [4.0, 4.0, 4.0], [0.0, 0.7, 1.45]])
_GOLDEN_SSE = [[120764.1509496049, 917662.0145064037, 168239.88255762536],
               [39515.33037107066, 196155.7903098633, 753448.1043748194]]


def test_error_sums_are_those_of_the_step_by_step_loop_bit_for_bit() -> None:
    pairs = [load_pair(DATA / "run-20-veh-30-pair-2030.csv"), load_pair(DATA / "run-20-veh-30-pair-2103.csv")]
    weights = [np.linspace(0.0, 2.0, p.n_samples) for p in pairs]
    sse, _ = simulate_batch(PairBatch.of(pairs, weights), _GOLDEN_THETA)
    assert sse.tolist() == _GOLDEN_SSE


def test_a_set_simulates_the_same_whatever_its_companions() -> None:
    # All sets at delta = 4 and s1 = 0 take the IDM's scalar shortcuts; a companion with
    # delta = 3 and s1 = 1 forces the per-element array path: the shared sets are unchanged.
    pair = load_pair(DATA / "run-20-veh-30-pair-2103.csv")
    shared = _GOLDEN_THETA.copy()
    shared[5] = 0.0
    odd = np.append(params_to_vector(replace(TRUTH, accel_exponent=3.0, jam_distance_nonlinear_m=1.0)), 0.4)
    alone_sse, alone_gaps = simulate_batch(PairBatch.of([pair]), shared, keep=True)
    mixed_sse, mixed_gaps = simulate_batch(PairBatch.of([pair]), np.column_stack([shared, odd]), keep=True)
    assert np.array_equal(mixed_sse[:, :3], alone_sse)
    assert np.array_equal(mixed_gaps[:, :, :3], alone_gaps)

