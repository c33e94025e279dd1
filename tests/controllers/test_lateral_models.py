from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import hwp_env  # noqa: F401
from controllers.human import HumanDriver, HumanDriverParams
from controllers.lateral_models import (
    LATERAL_MODELS,
    IntermittentDriver,
    IntermittentParams,
    NonlinearDriver,
    NonlinearParams,
    TwoPointDriver,
    TwoPointParams,
    lateral_params_from_dict,
    nonlinear_response_m,
)
from hwp_env.config import make_config
from hwp_env.dynamics import KinematicBicycle
from hwp_env.errors import ConfigError
from hwp_env.logs import GAZE_AOIS
from hwp_env.observation import OBS, OBSERVATION_FIELDS
from tests.controllers.test_human import drive_batched, drive_single

HEADWAYS = {90: 1.6, 100: 2.0, 110: 2.4, 120: 2.9}
#: No wander, no bias: the lateral motion is the leader response alone.
STILL = HumanDriverParams(HEADWAYS, wander_sd_m=0.0, lane_bias_m=0.0)
CONFIG = make_config()
DT = CONFIG.policy_dt_s
SPEED = 25.0
GAP = 40.0
STEP_AT_S = 5.0
FRONT, PANEL = GAZE_AOIS.index("front"), GAZE_AOIS.index("panel")


def _follow(driver, leader_offset, duration_s: float = 25.0) -> tuple[np.ndarray, np.ndarray]:
    """Closed loop without the simulator: the ego is a kinematic bicycle at constant speed
    behind a settled leader at a constant gap whose in-lane offset is ``leader_offset(t)``.

    Returns the sample times and the ego's lateral offset [m].
    """
    car = KinematicBicycle(0.0, 0.0, SPEED)
    times, ys = [], []
    for k in range(int(round(duration_s / DT))):
        t = k * DT
        offset = leader_offset(t)
        obs = np.zeros(len(OBSERVATION_FIELDS), dtype=np.float32)
        obs[OBS.ego_speed_mps] = car.v
        obs[OBS.ego_lateral_offset_m] = car.y
        obs[OBS.ego_heading_rad] = car.psi
        obs[OBS.ego_lateral_speed_mps] = car.lateral_speed
        obs[OBS.leader_present] = obs[OBS.leader_settled] = 1.0
        obs[OBS.leader_gap_m] = GAP
        obs[OBS.leader_lateral_offset_m] = obs[OBS.leader_lane_position_m] = offset
        action, _ = driver.predict(obs, episode_start=k == 0)
        times.append(t)
        ys.append(car.y)
        car.step(0.0, float(action[1]) * CONFIG.steering_range_rad, DT, CONFIG.vehicle_length_m)
    return np.array(times), np.array(ys)


def _step(size_m: float, at_s: float = STEP_AT_S, back_s: float = math.inf):
    return lambda t: size_m if at_s <= t < back_s else 0.0


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def _onset_s(times: np.ndarray, y: np.ndarray, threshold: float = 1e-4) -> float:
    moved = np.flatnonzero(np.abs(y) > threshold)
    return float(times[moved[0]]) if moved.size else math.inf


# -- two-point ---------------------------------------------------------------------------------


def test_two_point_response_follows_the_leader_grows_with_its_weight_and_lags_by_the_delay() -> None:
    peaks = {}
    for weight in (0.0, 0.4, 1.0):
        driver = TwoPointDriver(STILL, TwoPointParams(leader_weight=weight, perception_delay_s=0.2), CONFIG,
                                random_state=_rng())
        times, y = _follow(driver, _step(0.5))
        peaks[weight] = y.max()
        if weight == 0.0:
            assert np.all(y == 0.0)  # the road alone: nothing moves the driver
        else:
            assert y.max() > 0.04 and y.max() > -y.min()  # a same-direction (left) response first
            assert 0.2 <= _onset_s(times, y) - STEP_AT_S <= 0.3
    assert peaks[0.0] < peaks[0.4] < peaks[1.0]
    # Mirror image for a move to the right; a longer perception delay starts it later.
    _, y_right = _follow(TwoPointDriver(STILL, TwoPointParams(leader_weight=1.0, perception_delay_s=0.2), CONFIG,
                                        random_state=_rng()), _step(-0.5))
    np.testing.assert_allclose(y_right.min(), -peaks[1.0], rtol=1e-6)
    times, y_late = _follow(TwoPointDriver(STILL, TwoPointParams(leader_weight=1.0, perception_delay_s=0.45),
                                           CONFIG, random_state=_rng()), _step(0.5))
    assert 0.45 <= _onset_s(times, y_late) - STEP_AT_S <= 0.55


def test_two_point_lane_keeping_returns_to_the_path_and_is_not_eq5() -> None:
    # A held leader offset: the response is transient (the near-point integral brings the
    # driver back to its path), unlike Eq. 5, which would hold alpha times the offset.
    driver = TwoPointDriver(STILL, TwoPointParams(leader_weight=1.0), CONFIG, random_state=_rng())
    times, y = _follow(driver, _step(0.5), duration_s=40.0)
    assert y.max() > 0.1
    assert abs(y[times > 35.0]).max() < 0.02


def test_two_point_unaffected_driver_wanders_the_same_whatever_the_leader_does() -> None:
    params = HumanDriverParams(HEADWAYS, wander_sd_m=0.2, lane_bias_m=0.1)
    paths = []
    for size in (0.5, -0.5):
        driver = TwoPointDriver(params, TwoPointParams(leader_weight=0.0), CONFIG, random_state=_rng(3))
        paths.append(_follow(driver, _step(size))[1])
    np.testing.assert_array_equal(paths[0], paths[1])
    assert paths[0].std() > 0.02  # it does wander


# -- nonlinear ---------------------------------------------------------------------------------


def test_nonlinear_static_map_in_closed_form() -> None:
    params = NonlinearParams(gain_left=0.5, gain_right=0.8, dead_band_m=0.2, saturation_m=0.25)
    assert params.intended_offset_m(0.15) == 0.0 and params.intended_offset_m(-0.2) == 0.0
    assert params.intended_offset_m(0.4) == pytest.approx(0.5 * 0.2)
    assert params.intended_offset_m(-0.4) == pytest.approx(-0.8 * 0.2)
    assert params.intended_offset_m(0.9) == pytest.approx(0.25)  # 0.35 saturated
    assert params.intended_offset_m(-0.9) == pytest.approx(-0.25)


@pytest.mark.parametrize("size, expected", [(0.18, 0.0), (-0.18, 0.0), (0.4, 0.5 * 0.2), (-0.4, -0.8 * 0.2),
                                            (0.6, 0.2), (-0.6, -0.2)])
def test_nonlinear_driver_dead_band_side_gains_and_saturation(size, expected) -> None:
    params = NonlinearParams(gain_left=0.5, gain_right=0.8, dead_band_m=0.2, saturation_m=0.2, delay_s=0.4)
    times, y = _follow(NonlinearDriver(STILL, params, CONFIG, random_state=_rng()), _step(size))
    if expected == 0.0:
        assert np.all(y == 0.0)
    else:
        assert y[times > 20.0].mean() == pytest.approx(expected, abs=0.01)
        assert 0.4 <= _onset_s(times, y) - STEP_AT_S <= 0.5


# -- intermittent ------------------------------------------------------------------------------


def _gaze(front_windows: list[tuple[float, float]], duration_s: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    time_s = np.arange(int(duration_s * 25) + 1) / 25.0
    aoi = np.full(time_s.size, PANEL, dtype=np.int16)
    for start, end in front_windows:
        aoi[(time_s >= start) & (time_s < end)] = FRONT
    return time_s, aoi


def _intermittent(gaze, delay_s: float = 0.3) -> IntermittentDriver:
    return IntermittentDriver(STILL, IntermittentParams(gain=0.8, delay_s=delay_s, time_constant_s=0.5), CONFIG,
                              random_state=_rng(), gaze=gaze)


def test_intermittent_driver_does_not_respond_while_looking_elsewhere() -> None:
    _, y = _follow(_intermittent(_gaze([])), _step(0.5))
    assert np.all(y == 0.0)


def test_intermittent_driver_responds_only_from_front_glances() -> None:
    # The leader moves at 5 s; the driver looks at it only from 12 s to 12.5 s. The
    # correction starts a delay after the glance begins, and what that glance showed is
    # held: the leader's return at 15 s (unseen) does not bring the driver back.
    times, y = _follow(_intermittent(_gaze([(12.0, 12.5)])), _step(0.5, back_s=15.0))
    assert 12.3 <= _onset_s(times, y) <= 12.4
    assert np.all(y[times < 12.3] == 0.0)
    assert y[times > 20.0].mean() == pytest.approx(0.8 * 0.5, abs=0.01)
    # A second glance at 22 s sees the leader back at its lane centre.
    times, y = _follow(_intermittent(_gaze([(12.0, 12.5), (22.0, 22.5)])), _step(0.5, back_s=15.0), 30.0)
    assert y[(times > 20.0) & (times < 22.3)].mean() == pytest.approx(0.4, abs=0.01)
    assert abs(y[-1]) < 0.02


def test_intermittent_gaze_is_sample_and_hold() -> None:
    driver = _intermittent(_gaze([(1.0, 1.04)]))
    # Policy samples every 0.02 s; the gaze sample at 1.00 s covers [1.00, 1.04).
    assert [driver.looking_at_front(k) for k in (49, 50, 51, 52)] == [False, True, True, False]
    assert driver.looking_at_front(10_000) is False  # the last sample holds beyond the end


# -- shared parts ----------------------------------------------------------------------------


def test_every_model_shares_the_longitudinal_model() -> None:
    # Same params and seed: the same acceleration from the same observations, whatever steers.
    params = HumanDriverParams(HEADWAYS, reaction_time_s=0.6, gap_estimation_error=0.1,
                               relative_speed_error_per_s=0.01)
    env = gym.make("hwp/FollowingDriving-v0", config={"stage_speeds_kmh": [90.0]})
    observations = []
    obs, _ = env.reset(seed=1)
    for _ in range(1500):
        observations.append(obs)
        obs, *_ = env.step(np.array([0.2, 0.0], dtype=np.float32))
    drivers = [HumanDriver(params, CONFIG, random_state=_rng(5)),
               TwoPointDriver(params, TwoPointParams(leader_weight=0.5), CONFIG, random_state=_rng(5)),
               NonlinearDriver(params, NonlinearParams(gain_left=0.5), CONFIG, random_state=_rng(5)),
               _intermittent_with(params)]
    accel = [[d.predict(o, episode_start=i == 0)[0][0] for i, o in enumerate(observations)] for d in drivers]
    for other in accel[1:]:
        np.testing.assert_array_equal(other, accel[0])
    assert np.ptp(accel[0]) > 0.01


def _intermittent_with(params: HumanDriverParams) -> IntermittentDriver:
    return IntermittentDriver(params, IntermittentParams(gain=0.5), CONFIG, random_state=_rng(5),
                              gaze=_gaze([(0.0, 100.0)], 100.0))


def test_params_round_trip_and_errors() -> None:
    for params in (TwoPointParams(leader_weight=0.5), IntermittentParams(gain=0.4),
                   NonlinearParams(gain_left=0.3, gain_right=0.6)):
        assert lateral_params_from_dict(params.to_dict()) == params
        assert params.responds
        assert LATERAL_MODELS[params.model][0] is type(params)
    assert not TwoPointParams().responds and not IntermittentParams().responds and not NonlinearParams().responds
    assert TwoPointParams(leader_weight=0.5, perception_delay_s=0.25).nominal_alpha_tau == (0.5, 0.25)
    assert NonlinearParams(gain_left=0.2, gain_right=0.6, delay_s=0.3).nominal_alpha_tau == (pytest.approx(0.4), 0.3)
    with pytest.raises(ConfigError, match=r"leader_weight = 1.5 is out of range \[0, 1\]"):
        TwoPointParams(leader_weight=1.5)
    with pytest.raises(ConfigError, match=r"perception_delay_s = 0.8 is out of range \[0, 0.5\] s"):
        TwoPointParams(perception_delay_s=0.8)
    with pytest.raises(ConfigError, match=r"time_constant_s = 0.05 is out of range \[0.1, 5\] s"):
        IntermittentParams(time_constant_s=0.05)
    with pytest.raises(ConfigError, match=r"saturation_m = 0.0 is out of range \(0, 1\] m"):
        NonlinearParams(saturation_m=0.0)
    with pytest.raises(ConfigError, match=r"unknown intermittent parameter 'gains'"):
        IntermittentParams.from_dict({"model": "intermittent", "gains": 0.3})
    with pytest.raises(ConfigError, match=r"model = 'nonlinear': these are 'two-point' parameters"):
        TwoPointParams.from_dict(NonlinearParams().to_dict())
    with pytest.raises(ConfigError, match=r"lateral parameters need a 'model' in \('two-point', "):
        lateral_params_from_dict({"model": "eq5"})
    affected = HumanDriverParams(HEADWAYS, style="affected", alpha=0.5, tau_s=0.5)
    with pytest.raises(ConfigError, match=r"the two-point model has its own leader response: pass "
                                          r"HumanDriverParams with style='unaffected'"):
        TwoPointDriver(affected, TwoPointParams(), CONFIG, random_state=_rng())
    with pytest.raises(ConfigError, match=r"lateral must be NonlinearParams, got IntermittentParams"):
        NonlinearDriver(STILL, IntermittentParams(), CONFIG, random_state=_rng())
    with pytest.raises(ConfigError, match=r"TwoPointDriver steers: use action_mode='control'"):
        TwoPointDriver(STILL, TwoPointParams(), {"action_mode": "reference"}, random_state=_rng())


@pytest.mark.parametrize("gaze, match", [
    (None, r"gaze must be a pair \(time_s, aoi\)"),
    ((np.arange(3.0), np.zeros(2, dtype=int)), r"gaze time_s and aoi must be 1-D arrays of one non-zero length"),
    ((np.array([0.0, 0.0]), np.zeros(2, dtype=int)), r"gaze time_s must be finite and strictly increasing"),
    ((np.arange(2.0), np.array([0, 7])), r"gaze aoi must be integer codes in \[0, 3\]"),
    ((np.arange(2.0), np.array([0.0, 1.0])), r"gaze aoi must be integer codes"),
])
def test_intermittent_gaze_errors(gaze, match) -> None:
    with pytest.raises(ConfigError, match=match):
        IntermittentDriver(STILL, IntermittentParams(), CONFIG, random_state=_rng(), gaze=gaze)


# -- populations over arrays -------------------------------------------------------------------

POPULATION_CONFIG = {"stage_speeds_kmh": [90.0], "settle_s": 10.0}
LONGITUDINAL = [HumanDriverParams(HEADWAYS, wander_sd_m=0.15, lane_bias_m=0.05, reaction_time_s=0.6),
                HumanDriverParams({90: 1.2, 120: 2.0}, wander_sd_m=0.1, reaction_time_s=0.2, lateral_gain_per_s=2.0)]
LATERALS = {
    "two-point": [TwoPointParams(leader_weight=0.8, perception_delay_s=0.3),
                  TwoPointParams(leader_weight=0.3, perception_delay_s=0.1, near_distance_m=12.0, k_far=0.3)],
    "intermittent": [IntermittentParams(gain=0.8, delay_s=0.3), IntermittentParams(gain=0.5, delay_s=1.0,
                                                                                   time_constant_s=0.9)],
    "nonlinear": [NonlinearParams(gain_left=0.6, gain_right=0.9, dead_band_m=0.1),
                  NonlinearParams(gain_left=0.3, gain_right=0.4, saturation_m=0.5, delay_s=0.0)],
}


def _population_gazes() -> list[tuple[np.ndarray, np.ndarray]]:
    # Different glance patterns per copy: the gaze is each copy's own.
    return [_gaze([(t, t + 0.8) for t in np.arange(0.0, 200.0, 3.0)], 200.0),
            _gaze([(t, t + 2.0) for t in np.arange(1.0, 200.0, 5.0)], 200.0)]


def _family(model: str, params, lateral, rngs, gaze):
    cls = LATERAL_MODELS[model][1]
    extra = {"gaze": gaze} if model == "intermittent" else {}
    return cls(params, lateral, CONFIG, random_state=rngs, **extra)


@pytest.mark.parametrize("model", list(LATERALS))
def test_population_copy_k_is_driver_k_alone(model) -> None:
    seeds, gazes = [7, 8], _population_gazes()
    population = _family(model, LONGITUDINAL, LATERALS[model], [_rng(s) for s in seeds], gazes)
    copies = drive_batched(population, 2, 30, POPULATION_CONFIG)
    for k in range(2):
        alone = _family(model, LONGITUDINAL[k], LATERALS[model][k], _rng(seeds[k]), gazes[k])
        np.testing.assert_array_equal(copies[k], drive_single(alone, 30 + k, POPULATION_CONFIG))
    assert not np.array_equal(copies[0][:, 1], copies[1][:, 1])
    if model == "intermittent":
        assert population.looking_at_front(0, driver=0) and not population.looking_at_front(0, driver=1)


def test_nonlinear_response_map_over_arrays_is_the_params_map() -> None:
    params = NonlinearParams(gain_left=0.5, gain_right=0.8, dead_band_m=0.2, saturation_m=0.25)
    u = np.linspace(-1.0, 1.0, 41)
    mapped = nonlinear_response_m(u, params.gain_left, params.gain_right, params.dead_band_m, params.saturation_m)
    assert mapped.tolist() == [params.intended_offset_m(float(x)) for x in u]


def test_population_lateral_errors() -> None:
    with pytest.raises(ConfigError, match=r"a population of 2 drivers needs 2 lateral values, got 1"):
        TwoPointDriver(LONGITUDINAL, [TwoPointParams()], CONFIG, random_state=[_rng(), _rng()])
    with pytest.raises(ConfigError, match=r"a population of 2 drivers needs 2 gaze values, got 3"):
        IntermittentDriver(LONGITUDINAL, IntermittentParams(), CONFIG, random_state=[_rng(), _rng()],
                           gaze=(_population_gazes() * 2)[:3])
