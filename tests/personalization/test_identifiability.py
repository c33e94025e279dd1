"""Identifiability tools: block bootstrap weights, weighted fits, bounds, the standard check."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controllers.idm import IDMParams, equilibrium_gap_m
from hwp_env.units import KMH
from personalization import identifiability as ident
from personalization.car_following import load_pair
from personalization.idm_calibration import DEFAULT_BOUNDS, IDMCalibrator
from personalization.idm_simulation import (
    SIM_NAMES,
    PairBatch,
    simulate_batch,
    params_to_vector,
    simulate_gap,
)

DATA = Path(__file__).resolve().parents[1] / "data" / "fhwa"
PAIR = load_pair(DATA / "run-18-veh-32-pair-1691.csv")
CAR = IDMParams(desired_speed_mps=40.0, time_headway_s=1.4, max_accel_mps2=1.2, comfort_decel_mps2=2.0,
                accel_exponent=4.0, jam_distance_m=2.0, jam_distance_nonlinear_m=0.0)


def _theta(params: IDMParams, tau: float = 0.0) -> np.ndarray:
    return np.append(params_to_vector(params), tau)


def test_block_weights_sum_to_n_in_whole_blocks_and_repeat_under_a_seed() -> None:
    weights = ident.block_weights(203, np.random.default_rng(3))
    assert weights.sum() == 203 and weights.min() >= 0 and set(np.unique(weights)) <= {0, 1, 2, 3, 4, 5}
    np.testing.assert_array_equal(weights, ident.block_weights(203, np.random.default_rng(3)))
    assert not np.array_equal(weights, ident.block_weights(203, np.random.default_rng(4)))
    # A pair shorter than one block: one block covering every sample once.
    np.testing.assert_array_equal(ident.block_weights(7, np.random.default_rng(0)), np.ones(7))


def test_weighted_error_sum_is_the_weighted_sum_of_squared_gap_errors() -> None:
    weights = ident.block_weights(PAIR.n_samples, np.random.default_rng(1))
    theta = _theta(CAR, 0.4)
    sse, _ = simulate_batch(PairBatch.of([PAIR], [weights]), theta[:, None])
    err = simulate_gap(PAIR, CAR, 0.4) - PAIR.gap_m
    assert sse[0, 0] == pytest.approx(float(np.sum(weights[1:] * err[1:] ** 2)), rel=1e-9)
    with pytest.raises(ValueError, match="one array per pair"):
        PairBatch.of([PAIR], [weights[:-1]])


def test_unit_weights_give_the_unweighted_fit() -> None:
    kwargs = {"maxiter": 5, "popsize": 5, "polish": False}
    plain = IDMCalibrator(**kwargs).fit(PAIR)
    weighted = IDMCalibrator(**kwargs).fit(PAIR, sample_weight=np.ones(PAIR.n_samples))
    assert weighted.calibrated_ == plain.calibrated_ and weighted.rmspe_ == plain.rmspe_


def test_at_bound_and_identified_reasons() -> None:
    values = {**dict(zip(SIM_NAMES, _theta(CAR))), "time_headway_s": 0.1, "comfort_decel_mps2": 4.96}
    fitted = ["time_headway_s", "comfort_decel_mps2", "max_accel_mps2", "jam_distance_m"]
    assert ident.at_bound(values, fitted) == {"time_headway_s": "lower", "comfort_decel_mps2": "upper"}
    reasons = ident.identified(values, fitted, {"max_accel_mps2": (0.5, 2.6), "jam_distance_m": (1.0, 5.0)})
    assert reasons == {"time_headway_s": "at its lower search bound",
                       "comfort_decel_mps2": "at its upper search bound",
                       "max_accel_mps2": "bootstrap 90% interval spans 54% of the search range",
                       "jam_distance_m": ""}


def test_standard_check_headway_is_the_idm_equilibrium_and_tailgaters_are_flagged() -> None:
    slow = IDMParams(**{**CAR.__dict__, "desired_speed_mps": 30.0})
    tailgater = IDMParams(**{**CAR.__dict__, "time_headway_s": 0.1, "jam_distance_m": 0.0})
    close = IDMParams(**{**CAR.__dict__, "time_headway_s": 0.3, "jam_distance_m": 0.5})
    late = IDMParams(**{**CAR.__dict__, "time_headway_s": 0.8})
    sets = [_theta(CAR), _theta(slow), _theta(tailgater, 1.5), _theta(close), _theta(late, 0.8), _theta(late, 0.4)]
    check = ident.standard_check(np.array(sets))
    for kmh in (90, 120):
        expected = equilibrium_gap_m(kmh * KMH, CAR) / (kmh * KMH)
        assert check[f"headway_{kmh}_s"][0] == pytest.approx(expected, rel=0.01)
    assert list(check["follows_120"]) == [True, False, True, True, True, True] and np.isnan(check["headway_120_s"][1])
    assert list(check["collision"]) == [False, False, True, False, False, False]
    # close: a 0.35 s headway at 90 km/h; late (tau 0.8 s): a full brake at the IDM's 9 m/s^2 clip.
    assert check["headway_90_s"][3] < 0.5 and check["max_decel_mps2"][4] == pytest.approx(9.0, abs=0.05)
    assert list(check["implausible"]) == [False, False, True, True, True, False]
    assert 2.9 < check["max_decel_mps2"][0] < 8.5 and 2.9 < check["max_decel_mps2"][5] < 8.5


def test_identifiability_table_shares_and_widths() -> None:
    base = _theta(CAR)
    low = base.copy()
    low[SIM_NAMES.index("time_headway_s")] = DEFAULT_BOUNDS["time_headway_s"][0]
    boot = [np.vstack([base, base + 0.39]), np.vstack([low, low])]
    rows = {r["parameter"]: r for r in ident.identifiability_table(np.vstack([base, low]), ["time_headway_s"], boot)}
    row = rows["time_headway_s"]
    assert row["lower"] == 0.5 and row["upper"] == 0.0 and row["median"] == pytest.approx(0.75)
    assert row["median_width"] == pytest.approx(0.9 * 0.39 / 2) and row["not_identified"] == 0.5


def test_summarise_truncation_measures_against_the_whole_pair_fit() -> None:
    whole = {**dict(zip(SIM_NAMES, _theta(CAR))), "pair_id": "p", "duration_s": 60.0, "whole": True,
             "n_at_bound": 0, "full_rmspe": 0.05}
    cut = {**whole, "duration_s": 10.0, "whole": False, "time_headway_s": CAR.time_headway_s + 0.39,
           "n_at_bound": 2, "full_rmspe": 0.4}
    (row,) = ident.summarise_truncation([whole, cut], ["time_headway_s", "max_accel_mps2"])
    assert row["duration_s"] == 10.0 and row["n"] == 1.0 and row["at_bound"] == 2.0
    assert row["time_headway_s"] == pytest.approx(0.1) and row["max_accel_mps2"] == 0.0
    assert row["full_rmspe"] == pytest.approx(0.4)


def test_truncate_pair_keeps_the_first_seconds() -> None:
    cut = ident.truncate_pair(PAIR, 5.0)
    assert cut.duration_s == pytest.approx(5.0) and cut.n_samples == 51
    np.testing.assert_array_equal(cut.gap_m, PAIR.gap_m[:51])
