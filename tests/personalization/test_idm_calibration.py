"""Closed-loop IDM simulation, RMSPE, calibration with known truth, baselines, validation."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controllers.idm import IDMParams, equilibrium_gap_m
from personalization.car_following import CarFollowingPair, load_pair, load_pairs
from personalization.idm_calibration import (
    IDMCalibrator,
    fit_time_headway_only,
    leave_one_out,
    leave_one_out_tasks,
    params_to_vector,
    pooled_prior,
    rule_time_headway,
    simulate_gap,
    simulate_gaps,
    spacing_rmspe,
    table1_params,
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


def _synthetic(pair: CarFollowingPair, params: IDMParams, pair_id: str = "synthetic") -> CarFollowingPair:
    """The recorded leader, followed by an IDM driver from the recorded initial state."""
    gap = simulate_gap(pair, params)
    follower_x = pair.leader_position_m - pair.vehicle_length_m - gap
    speed = np.gradient(follower_x, pair.time_s)
    return replace(
        pair, pair_id=pair_id, follower_position_m=follower_x, follower_speed_mps=speed, gap_m=gap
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


def test_calibration_recovers_known_parameters() -> None:
    leader = load_pair(DATA / "run-20-veh-30-pair-2103.csv")
    synthetic = _synthetic(leader, TRUTH)
    calibrator = IDMCalibrator(random_state=1).fit(synthetic)
    assert calibrator.rmspe_ < 2e-3
    assert calibrator.params_.accel_exponent == 4.0
    # T, s0 and s1 trade off on one pair; the steady-state gap they make is identified.
    speed = float(np.mean(synthetic.follower_speed_mps))
    assert equilibrium_gap_m(speed, calibrator.params_) == pytest.approx(
        equilibrium_gap_m(speed, TRUTH), rel=0.05
    )
    assert calibrator.fitted_names_ == (
        "desired_speed_mps", "time_headway_s", "max_accel_mps2", "comfort_decel_mps2",
        "jam_distance_m", "jam_distance_nonlinear_m",
    )
    # The fit reproduces the truth on another leader trajectory too.
    other = _synthetic(load_pair(DATA / "run-20-veh-30-pair-2082.csv"), TRUTH, "other")
    assert calibrator.rmspe(other) < 0.05


def test_calibration_with_fixed_jam_and_speed_recovers_t_a_b() -> None:
    synthetic = _synthetic(load_pair(DATA / "run-20-veh-30-pair-2103.csv"), TRUTH)
    fixed = {"desired_speed_mps": 33.0, "jam_distance_nonlinear_m": 0.0, "jam_distance_m": 2.5}
    params = IDMCalibrator(fixed=fixed, random_state=2).fit(synthetic).params_
    assert params.time_headway_s == pytest.approx(TRUTH.time_headway_s, abs=0.05)
    assert params.max_accel_mps2 == pytest.approx(TRUTH.max_accel_mps2, rel=0.2)


def test_joint_calibration_and_seeded_reproducibility() -> None:
    pairs = [
        _synthetic(load_pair(DATA / f"run-20-veh-30-pair-{i}.csv"), TRUTH, str(i))
        for i in (2030, 2082)
    ]
    first = IDMCalibrator(random_state=3).fit(pairs)
    second = IDMCalibrator(random_state=3).fit(pairs)
    assert first.params_ == second.params_
    assert first.rmspe_ < 3e-3 and first.pair_ids_ == ("2030", "2082")


def test_time_headway_only_fit_recovers_t() -> None:
    leader = load_pair(DATA / "run-20-veh-30-pair-2030.csv")
    synthetic = _synthetic(leader, table1_params(1.7))
    params, rmspe = fit_time_headway_only(synthetic)
    assert params.time_headway_s == pytest.approx(1.7, abs=0.01) and rmspe < 1e-3
    real = load_pair(DATA / "run-20-veh-30-pair-2103.csv")
    assert 0.5 < rule_time_headway(real) < 3.0
    assert rule_time_headway(load_pair(DATA / "run-20-veh-30-pair-2030.csv")) is None


def test_prior_pulls_towards_its_centre() -> None:
    pair = load_pair(DATA / "run-19-veh-78-pair-2003.csv")  # 5 s: weakly identified
    prior = pooled_prior([TRUTH, TRUTH], weight=1.0)
    fitted = IDMCalibrator(prior=prior, polish=False).fit(pair).params_
    assert fitted.time_headway_s == pytest.approx(TRUTH.time_headway_s, abs=0.2)


def test_leave_one_out_on_real_pairs() -> None:
    pairs = load_pairs([DATA])
    tasks = leave_one_out_tasks(pairs, min_duration_s=15.0)
    held = sorted(h.pair_id for h, _ in tasks)
    assert held == ["run-18-veh-32-pair-1691", "run-20-veh-30-pair-2030",
                    "run-20-veh-30-pair-2082", "run-20-veh-30-pair-2103"]
    results = leave_one_out([p for p in pairs if p.driver_id == "run-20-veh-30"])
    assert len(results) == 3
    for r in results:
        assert r.pair_id not in r.calibration_pair_ids
        assert 0.0 < r.calibration_rmspe < 0.2 and 0.0 < r.validation_rmspe < 1.0


def test_predict_before_fit_raises() -> None:
    from sklearn.exceptions import NotFittedError

    with pytest.raises(NotFittedError, match="call fit"):
        IDMCalibrator().predict(load_pair(DATA / "run-19-veh-78-pair-1936.csv"))
    with pytest.raises(ValueError, match="unknown parameter"):
        IDMCalibrator(fixed={"v0": 30.0}).fit(load_pair(DATA / "run-19-veh-78-pair-1936.csv"))
