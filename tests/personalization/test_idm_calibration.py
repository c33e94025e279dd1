"""IDM calibration with known truth, the T_p-only baseline, priors and pair weighting."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controllers.idm import IDMParams, equilibrium_gap_m
from hwp_env.errors import ConfigError
from personalization.car_following import CarFollowingPair, load_pair
from personalization.idm_calibration import (
    IDMCalibrator,
    ParameterPrior,
    fit_time_headway_only,
    pooled_prior,
    rule_time_headway,
    table1_params,
)
from personalization.idm_simulation import PARAM_NAMES, simulate_gap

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


def _synthetic(
    pair: CarFollowingPair, params: IDMParams, pair_id: str = "synthetic", reaction_time_s: float = 0.0
) -> CarFollowingPair:
    """The recorded leader, followed by an IDM driver from the recorded initial state."""
    gap = simulate_gap(pair, params, reaction_time_s)
    follower_x = pair.leader_position_m - pair.vehicle_length_m - gap
    speed = np.gradient(follower_x, pair.time_s)
    return replace(
        pair, pair_id=pair_id, follower_position_m=follower_x, follower_speed_mps=speed, gap_m=gap
    )


def test_calibration_recovers_known_parameters() -> None:
    leader = load_pair(DATA / "run-20-veh-30-pair-2103.csv")
    synthetic = _synthetic(leader, TRUTH)
    calibrator = IDMCalibrator(fit_reaction_time=False, random_state=1).fit(synthetic)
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
    assert calibrator.reaction_time_s_ == 0.0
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
    free = IDMCalibrator(polish=False).fit(pair).params_
    assert fitted.time_headway_s == pytest.approx(TRUTH.time_headway_s, abs=0.2)
    # The prior moved the fit: its parameters sit much closer to the prior's centre than the
    # fit without a prior (a prior that did nothing would fail here).
    names = [n for n in PARAM_NAMES if n != "accel_exponent"]
    distance = {
        label: np.array([abs(getattr(p, n) - getattr(TRUTH, n)) for n in names])
        for label, p in (("prior", fitted), ("free", free))
    }
    assert distance["prior"].sum() < 0.5 * distance["free"].sum()


def test_predict_before_fit_raises() -> None:
    from sklearn.exceptions import NotFittedError

    with pytest.raises(NotFittedError, match="call fit"):
        IDMCalibrator().predict(load_pair(DATA / "run-19-veh-78-pair-1936.csv"))
    with pytest.raises(ValueError, match="unknown parameter"):
        IDMCalibrator(fixed={"v0": 30.0}).fit(load_pair(DATA / "run-19-veh-78-pair-1936.csv"))


def test_calibration_recovers_a_known_reaction_time() -> None:
    leader = load_pair(DATA / "run-20-veh-30-pair-2103.csv")
    synthetic = _synthetic(leader, TRUTH, reaction_time_s=0.8)
    fixed = {n: getattr(TRUTH, n) for n in PARAM_NAMES if n != "time_headway_s"}
    calibrator = IDMCalibrator(fixed=fixed, random_state=4).fit(synthetic)
    assert calibrator.reaction_time_s_ == pytest.approx(0.8, abs=0.05)
    assert calibrator.params_.time_headway_s == pytest.approx(TRUTH.time_headway_s, abs=0.05)
    assert calibrator.calibrated_["reaction_time_s"] == calibrator.reaction_time_s_
    # Without a reaction time the same follower is fitted worse.
    undelayed = IDMCalibrator(fixed=fixed, fit_reaction_time=False, random_state=4).fit(synthetic)
    assert undelayed.reaction_time_s_ == 0.0 and undelayed.rmspe_ > 2 * calibrator.rmspe_
    assert calibrator.rmspe(synthetic) == pytest.approx(calibrator.rmspe_)


def test_equal_pair_weighting_and_log_prior() -> None:
    pairs = [
        _synthetic(load_pair(DATA / f"run-20-veh-30-pair-{i}.csv"), TRUTH, str(i))
        for i in (2030, 2082)
    ]
    fit = IDMCalibrator(pair_weighting="equal", fit_reaction_time=False, random_state=3).fit(pairs)
    assert fit.rmspe_ < 3e-3
    prior = pooled_prior([TRUTH, replace(TRUTH, time_headway_s=1.8)], weight=1.0, log_space=True)
    assert prior.log_space and prior.centre["time_headway_s"] == pytest.approx(np.expm1(np.mean(np.log1p([1.2, 1.8]))))
    pair = load_pair(DATA / "run-19-veh-78-pair-2003.csv")
    fitted = IDMCalibrator(prior=prior, polish=False).fit(pair).params_
    assert fitted.time_headway_s == pytest.approx(prior.centre["time_headway_s"], abs=0.3)
    with pytest.raises(ValueError, match="pair_weighting"):
        IDMCalibrator(pair_weighting="pairs").fit(pair)


def test_bounds_and_prior_are_checked() -> None:
    pair = load_pair(DATA / "run-19-veh-78-pair-1936.csv")
    with pytest.raises(ConfigError, match=r"IDMCalibrator.bounds\['time_headway_s'\]\[1\] = 1.0 is out of range \(2, inf\)"):
        IDMCalibrator(bounds={"time_headway_s": (2.0, 1.0)}).fit(pair)
    with pytest.raises(ConfigError, match=r"ParameterPrior.scale\['time_headway_s'\] = 0.0 is out of range \(0, inf\)"):
        ParameterPrior(centre={"time_headway_s": 1.2}, scale={"time_headway_s": 0.0})
    with pytest.raises(ConfigError, match=r"ParameterPrior.weight = -1.0 is out of range \[0, inf\)"):
        ParameterPrior(centre={}, scale={}, weight=-1.0)
