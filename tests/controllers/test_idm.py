from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hwp_env.dynamics import IDM_EMERGENCY_DECEL_MPS2
from hwp_env.units import KMH
from controllers.idm import (
    HEADWAY_MODES,
    IDM_MIN_TIME_HEADWAY_S,
    PILOT_DESIRED_SPEED_MPS,
    IDMParams,
    PersonalHeadway,
    equilibrium_gap_m,
    idm_acceleration,
    idm_acceleration_array,
    idm_time_headway_for,
    interpolate_headway,
    realised_time_headway_s,
)
from hwp_env.errors import ConfigError

TABLE1 = IDMParams()
PILOT = IDMParams(desired_speed_mps=PILOT_DESIRED_SPEED_MPS)
STAGE_SPEEDS_MPS = [kph * KMH for kph in (90, 100, 110, 120)]


def _exactly(message: str) -> str:
    """A ``match`` pattern for the whole one-line message."""
    return f"^{re.escape(message)}$"


def test_table1_defaults() -> None:
    assert TABLE1.desired_speed_mps == pytest.approx(120 / 3.6)
    assert (TABLE1.max_accel_mps2, TABLE1.comfort_decel_mps2) == (0.73, 1.67)
    assert (TABLE1.accel_exponent, TABLE1.jam_distance_m, TABLE1.jam_distance_nonlinear_m) == (
        4.0,
        2.0,
        0.0,
    )
    assert PILOT_DESIRED_SPEED_MPS == pytest.approx(150 / 3.6)


def test_free_road_acceleration_closed_form() -> None:
    for v in (0.0, 10.0, 25.0, 33.0, 40.0):
        expected = 0.73 * (1.0 - (v / TABLE1.desired_speed_mps) ** 4)
        assert idm_acceleration(v, None, 0.0, TABLE1) == pytest.approx(expected, abs=1e-12)
        assert idm_acceleration(v, math.inf, 5.0, TABLE1) == pytest.approx(expected, abs=1e-12)


def test_closed_form_with_leader_and_s1() -> None:
    params = IDMParams(jam_distance_nonlinear_m=3.0, time_headway_s=1.2)
    v, s, dv = 20.0, 40.0, 2.0
    v0, a, b = params.desired_speed_mps, params.max_accel_mps2, params.comfort_decel_mps2
    s_star = 2.0 + 3.0 * math.sqrt(v / v0) + v * 1.2 + v * dv / (2 * math.sqrt(a * b))
    expected = a * (1 - (v / v0) ** 4 - (s_star / s) ** 2)
    assert idm_acceleration(v, s, dv, params) == pytest.approx(expected, rel=1e-12)


def test_fast_receding_leader_clips_dynamic_term() -> None:
    # v*T + v*dv/(2 sqrt(ab)) < 0: only the jam distance remains in s*.
    v, s, dv = 10.0, 20.0, -30.0
    expected = 0.73 * (1 - (v / TABLE1.desired_speed_mps) ** 4 - (2.0 / s) ** 2)
    assert idm_acceleration(v, s, dv, TABLE1) == pytest.approx(expected, rel=1e-12)


def test_negative_speed_counts_as_zero() -> None:
    assert idm_acceleration(-3.0, 30.0, -3.0, TABLE1) == idm_acceleration(0.0, 30.0, -3.0, TABLE1)


@pytest.mark.parametrize("gap", [0.0, -1.0, -100.0])
def test_non_positive_gap_gives_emergency_braking(gap: float) -> None:
    assert idm_acceleration(20.0, gap, 0.0, TABLE1) == -IDM_EMERGENCY_DECEL_MPS2


def test_output_clipped_at_emergency_deceleration() -> None:
    assert idm_acceleration(30.0, 0.01, 10.0, TABLE1) == -IDM_EMERGENCY_DECEL_MPS2


def test_array_broadcasting_per_vehicle_desired_speed() -> None:
    speeds = np.array([20.0, 25.0, 30.0])
    v0 = np.array([30.0, 35.0, 40.0])
    gaps = np.array([np.inf, 50.0, 0.0])
    out = idm_acceleration_array(speeds, gaps, 1.0, v0, 1.5, 0.73, 1.67, 4.0, 2.0, 0.0)
    assert out.shape == (3,)
    for i in range(3):
        single = idm_acceleration(
            speeds[i], gaps[i], 1.0, IDMParams(desired_speed_mps=v0[i])
        )
        assert out[i] == pytest.approx(single, rel=1e-12)
    assert isinstance(idm_acceleration(20.0, 50.0, 0.0, TABLE1), float)


@pytest.mark.parametrize("params", [TABLE1, PILOT, IDMParams(jam_distance_nonlinear_m=4.0)])
def test_equilibrium_gap_closed_form_zero_acceleration(params: IDMParams) -> None:
    for v in (5.0, 25.0, 30.0):
        gap = equilibrium_gap_m(v, params)
        rel = v / params.desired_speed_mps
        expected = (
            params.jam_distance_m
            + params.jam_distance_nonlinear_m * math.sqrt(rel)
            + v * params.time_headway_s
        ) / math.sqrt(1 - rel**4)
        assert gap == pytest.approx(expected, rel=1e-12)
        assert abs(idm_acceleration(v, gap, 0.0, params)) < 1e-9


def test_equilibrium_gap_infinite_at_or_above_desired_speed() -> None:
    assert equilibrium_gap_m(TABLE1.desired_speed_mps, TABLE1) == math.inf
    assert equilibrium_gap_m(40.0, TABLE1) == math.inf
    assert equilibrium_gap_m(0.0, TABLE1) == pytest.approx(2.0)


def test_equilibrium_gap_at_and_above_desired_speed_warns_nothing() -> None:
    v0 = TABLE1.desired_speed_mps
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert equilibrium_gap_m(v0, TABLE1) == math.inf  # 1 - (v/v0)^4 is exactly 0 here
        assert equilibrium_gap_m([0.0, v0, 40.0], TABLE1).tolist() == [2.0, math.inf, math.inf]
        assert realised_time_headway_s(1.5, v0, TABLE1) == math.inf


def test_equilibrium_gap_of_a_nan_speed_is_nan_not_infinite() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gaps = equilibrium_gap_m([math.nan, 0.0, TABLE1.desired_speed_mps], TABLE1)
    assert math.isnan(gaps[0]) and gaps[1:].tolist() == [2.0, math.inf]
    assert math.isnan(equilibrium_gap_m(math.nan, TABLE1))


def _simulate_follow(params: IDMParams, leader_speed: float, gap: float, speed: float,
                     duration_s: float, dt: float = 0.02) -> tuple[float, float, float]:
    """Semi-implicit Euler follower behind a constant-speed leader."""
    min_gap = gap
    for _ in range(int(duration_s / dt)):
        accel = idm_acceleration(speed, gap, speed - leader_speed, params)
        speed = max(speed + accel * dt, 0.0)
        gap += (leader_speed - speed) * dt
        min_gap = min(min_gap, gap)
    return gap, speed, min_gap


def test_simulated_follower_settles_at_equilibrium_gap() -> None:
    v = 25.0
    expected = equilibrium_gap_m(v, TABLE1)
    gap, speed, _ = _simulate_follow(TABLE1, v, gap=20.0, speed=20.0, duration_s=300.0)
    assert speed == pytest.approx(v, abs=1e-4)
    assert gap == pytest.approx(expected, rel=1e-4)
    assert expected > 2.0 + v * TABLE1.time_headway_s + 1.0  # not the naive s0 + vT


def test_approach_stopped_vehicle_from_120_kph_stops_with_positive_gap() -> None:
    gap, speed, min_gap = _simulate_follow(
        TABLE1, 0.0, gap=800.0, speed=120 * KMH, duration_s=200.0
    )
    assert speed == pytest.approx(0.0, abs=1e-3)
    assert min_gap > 0.0
    assert 0.0 < gap <= 800.0
    assert gap == pytest.approx(TABLE1.jam_distance_m, abs=0.5)


_finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
_positive = st.floats(min_value=0.01, max_value=100.0)


@settings(max_examples=200, deadline=None)
@given(v=_finite, s=_finite, dv=_finite, v0=_positive, t=_positive, a=_positive, b=_positive,
       delta=st.floats(0.5, 8.0), s0=st.floats(0.0, 10.0), s1=st.floats(0.0, 10.0))
def test_acceleration_finite_and_bounded(v, s, dv, v0, t, a, b, delta, s0, s1) -> None:
    accel = float(idm_acceleration_array(v, s, dv, v0, t, a, b, delta, s0, s1))
    assert math.isfinite(accel)
    assert -IDM_EMERGENCY_DECEL_MPS2 <= accel <= a


@settings(max_examples=200, deadline=None)
@given(v=st.floats(-10.0, 60.0), dv=st.floats(-40.0, 40.0), s_a=st.floats(-50.0, 1e4),
       s_b=st.floats(-50.0, 1e4))
def test_acceleration_monotone_in_gap(v: float, dv: float, s_a: float, s_b: float) -> None:
    low, high = sorted((s_a, s_b))
    assert idm_acceleration(v, low, dv, TABLE1) <= idm_acceleration(v, high, dv, TABLE1)
    assert idm_acceleration(v, high, dv, TABLE1) <= idm_acceleration(v, None, dv, TABLE1)


@pytest.mark.parametrize("speed", STAGE_SPEEDS_MPS)
@pytest.mark.parametrize("desired", [0.85, 1.5, 2.5, 4.39])
def test_mapped_headway_is_realised(speed: float, desired: float) -> None:
    idm_t = idm_time_headway_for(desired, speed, PILOT)
    assert idm_t < desired
    assert realised_time_headway_s(idm_t, speed, PILOT) == pytest.approx(desired, abs=1e-6)
    # Zero acceleration exactly at the desired gap v * T_des.
    params = PILOT.with_time_headway(idm_t)
    assert abs(idm_acceleration(speed, speed * desired, 0.0, params)) < 1e-9


def test_literal_mode_reproduces_paper_overshoot() -> None:
    assert idm_time_headway_for(2.0, 25.0, TABLE1, mode="literal") == 2.0
    no_jam = IDMParams(jam_distance_m=0.0)
    for kph, factor in ((90, 1.2094), (110, 1.8445)):
        v = kph * KMH
        assert realised_time_headway_s(2.0, v, no_jam) / 2.0 == pytest.approx(factor, abs=1e-3)
        for t_p in (1.5, 2.5, 3.5):  # with s0 = 2 m the jam distance adds ~0.1 s
            ratio = realised_time_headway_s(t_p, v, TABLE1) / t_p
            assert factor < ratio < factor + 0.1
    assert realised_time_headway_s(2.0, 120 * KMH, TABLE1) == math.inf


def test_docstring_table_numbers() -> None:
    rows = {90: (1.911, 1.694, 1.319), 100: (2.185, 1.755, 1.272), 110: (2.887, 1.857, 1.199)}
    for kph, (literal_120, literal_150, mapped) in rows.items():
        v = kph * KMH
        assert realised_time_headway_s(1.5, v, TABLE1) == pytest.approx(literal_120, abs=5e-4)
        assert realised_time_headway_s(1.5, v, PILOT) == pytest.approx(literal_150, abs=5e-4)
        assert idm_time_headway_for(1.5, v, PILOT) == pytest.approx(mapped, abs=5e-4)


def test_mapping_floors_when_jam_distance_dominates() -> None:
    assert idm_time_headway_for(1.5, 1.0, PILOT) == IDM_MIN_TIME_HEADWAY_S
    assert idm_time_headway_for(1.5, 0.0, PILOT) == IDM_MIN_TIME_HEADWAY_S


def test_mapping_errors() -> None:
    assert HEADWAY_MODES == ("realised", "literal")
    with pytest.raises(ConfigError, match=r"mode = 'paper' is not one of"):
        idm_time_headway_for(1.5, 25.0, PILOT, mode="paper")
    with pytest.raises(ConfigError, match=r"desired_headway_s = -1.0 is out of range \(0, inf\)"):
        idm_time_headway_for(-1.0, 25.0, PILOT)
    with pytest.raises(ConfigError, match=r"speed_mps = 33.3+\d* is out of range \(0, 33.3+\d*\)"):
        idm_time_headway_for(1.5, 120 * KMH, TABLE1)
    with pytest.raises(ConfigError, match=r"speed_mps = 0.0 is out of range \(0, inf\) m/s"):
        realised_time_headway_s(1.5, 0.0, PILOT)


@pytest.mark.parametrize(
    ("field", "value", "pattern"),
    [
        ("desired_speed_mps", 0.0, r"desired_speed_mps = 0.0 is out of range \(0, inf\) m/s"),
        ("time_headway_s", -1.0, r"time_headway_s = -1.0 is out of range \(0, inf\) s"),
        ("max_accel_mps2", math.nan, r"max_accel_mps2 = nan must be finite"),
        ("comfort_decel_mps2", math.inf, r"comfort_decel_mps2 = inf must be finite"),
        ("accel_exponent", 0.0, r"accel_exponent = 0.0 is out of range \(0, inf\)"),
        ("jam_distance_m", -0.5, r"jam_distance_m = -0.5 is out of range \[0, inf\) m"),
        ("jam_distance_nonlinear_m", -1.0, r"jam_distance_nonlinear_m = -1.0 is out of range"),
        ("time_headway_s", "1.5", r"time_headway_s = '1.5' must be a real number"),
    ],
)
def test_params_validation(field: str, value: object, pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        IDMParams(**{field: value})


def test_params_frozen() -> None:
    with pytest.raises(AttributeError):
        TABLE1.time_headway_s = 2.0  # type: ignore[misc]


def test_interpolate_headway() -> None:
    bands = [25.0, 27.5, 30.0]
    headways = [1.0, 2.0, 4.0]
    assert interpolate_headway(bands, headways, 26.25) == pytest.approx(1.5)
    assert interpolate_headway(bands, headways, 28.75) == pytest.approx(3.0)
    assert interpolate_headway(bands, headways, 10.0) == 1.0  # held below the range
    assert interpolate_headway(bands, headways, 50.0) == 4.0  # held above the range
    np.testing.assert_allclose(interpolate_headway(bands, headways, [25.0, 30.0]), [1.0, 4.0])


def test_interpolate_headway_errors() -> None:
    with pytest.raises(ConfigError, match=r"must be non-empty 1-D arrays of the same length"):
        interpolate_headway([25.0, 30.0], [1.0], 26.0)
    with pytest.raises(ConfigError, match=r"band_speeds_mps = \[30.0, 25.0\] must be finite and"):
        interpolate_headway([30.0, 25.0], [1.0, 2.0], 26.0)
    with pytest.raises(ConfigError, match=r"headways_s = \[1.0, 0.0\] must be finite and in"):
        interpolate_headway([25.0, 30.0], [1.0, 0.0], 26.0)


def test_personal_headway_from_kph() -> None:
    headway = PersonalHeadway.from_kph({110: 0.85, 90: 1.50, 120: 1.25, 100: 1.11})
    assert headway.band_speeds_mps == pytest.approx((25.0, 100 / 3.6, 110 / 3.6, 120 / 3.6))
    assert headway.at(95 * KMH) == pytest.approx((1.50 + 1.11) / 2)
    assert headway.at(130 * KMH) == pytest.approx(1.25)
    with pytest.raises(ConfigError, match=r"headways_s = \[1.0, -2.0\]"):
        PersonalHeadway((25.0, 30.0), (1.0, -2.0))


@pytest.mark.parametrize(
    ("field", "bad", "inside", "message"),
    [
        ("desired_speed_mps", -1.0, 1e-9, "desired_speed_mps = -1.0 is out of range (0, inf) m/s"),
        ("time_headway_s", 0.0, 1e-9, "time_headway_s = 0.0 is out of range (0, inf) s"),
        ("max_accel_mps2", 0.0, 1e-9, "max_accel_mps2 = 0.0 is out of range (0, inf) m/s2"),
        ("comfort_decel_mps2", -1.67, 1e-9,
         "comfort_decel_mps2 = -1.67 is out of range (0, inf) m/s2"),
        ("accel_exponent", -4.0, 1e-9,
         "accel_exponent = -4.0 is out of range (0, inf) (dimensionless)"),
        ("jam_distance_m", -2.0, 0.0, "jam_distance_m = -2.0 is out of range [0, inf) m"),
        ("jam_distance_nonlinear_m", -0.1, 0.0,
         "jam_distance_nonlinear_m = -0.1 is out of range [0, inf) m"),
    ],
)
def test_each_param_is_checked_with_its_name_range_and_unit(
    field: str, bad: float, inside: float, message: str
) -> None:
    with pytest.raises(ConfigError, match=_exactly(message)):
        IDMParams(**{field: bad})
    assert getattr(IDMParams(**{field: inside}), field) == inside  # just inside the range


def test_scalar_inputs_give_a_float_and_arrays_an_array() -> None:
    v0 = TABLE1.desired_speed_mps
    assert type(idm_acceleration(20.0, 50.0, 0.0, TABLE1)) is float
    assert type(equilibrium_gap_m(25.0, TABLE1)) is float
    assert type(equilibrium_gap_m(v0, TABLE1)) is float
    assert type(interpolate_headway([25.0, 30.0], [1.0, 2.0], 26.0)) is float
    assert type(PersonalHeadway((25.0, 30.0), (1.0, 2.0)).at(26.0)) is float
    speeds = np.array([20.0, 25.0])
    accel = idm_acceleration(speeds, np.array([50.0, np.inf]), 1.0, TABLE1)
    assert isinstance(accel, np.ndarray) and accel.shape == (2,)
    assert accel.tolist() == [idm_acceleration(20.0, 50.0, 1.0, TABLE1),
                              idm_acceleration(25.0, None, 1.0, TABLE1)]
    one = idm_acceleration(np.array([20.0]), 50.0, 1.0, TABLE1)  # one vehicle stays an array
    assert isinstance(one, np.ndarray) and one.shape == (1,)
    gaps = equilibrium_gap_m(np.array([25.0]), TABLE1)
    assert isinstance(gaps, np.ndarray) and gaps.shape == (1,)
    assert PersonalHeadway((25.0, 30.0), (1.0, 2.0)).at([26.0]).shape == (1,)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: idm_time_headway_for(1.5, 25.0, PILOT, mode="paper"),
         "mode = 'paper' is not one of ('realised', 'literal')"),
        (lambda: idm_time_headway_for(0.0, 25.0, PILOT),
         "desired_headway_s = 0.0 is out of range (0, inf) s"),
        (lambda: idm_time_headway_for(1.5, math.nan, PILOT), "speed_mps = nan must be finite"),
        (lambda: idm_time_headway_for(1.5, "25", PILOT), "speed_mps = '25' must be a real number"),
        (lambda: idm_time_headway_for(1.5, 30.0, IDMParams(desired_speed_mps=30.0)),
         "speed_mps = 30.0 is out of range (0, 30.0) m/s: no IDM equilibrium exists at or above "
         "the desired speed; raise desired_speed_mps (the pilot uses PILOT_DESIRED_SPEED_MPS = "
         "41.667 m/s)"),
        (lambda: idm_time_headway_for(1.5, 45.0, IDMParams(desired_speed_mps=30.0)),
         "speed_mps = 45.0 is out of range (0, 30.0) m/s: no IDM equilibrium exists at or above "
         "the desired speed; raise desired_speed_mps (the pilot uses PILOT_DESIRED_SPEED_MPS = "
         "41.667 m/s)"),
        (lambda: realised_time_headway_s(1.5, -1.0, PILOT),
         "speed_mps = -1.0 is out of range (0, inf) m/s"),
    ],
)
def test_each_mapping_error_is_one_exact_line(call, message: str) -> None:
    with pytest.raises(ConfigError, match=_exactly(message)):
        call()


@pytest.mark.parametrize("speed", [1e-3, 0.5, 1.0, 1.5])
def test_mapping_without_jam_distance_is_not_floored_at_low_speed(speed: float) -> None:
    # With s0 = s1 = 0 only the free-road factor shortens T, at any speed > 0.
    no_jam = IDMParams(desired_speed_mps=PILOT_DESIRED_SPEED_MPS, jam_distance_m=0.0)
    expected = 1.5 * math.sqrt(1.0 - (speed / PILOT_DESIRED_SPEED_MPS) ** 4)
    idm_t = idm_time_headway_for(1.5, speed, no_jam)
    assert idm_t == pytest.approx(expected, rel=1e-12)
    assert realised_time_headway_s(idm_t, speed, no_jam) == pytest.approx(1.5, rel=1e-12)


@pytest.mark.parametrize("speed", STAGE_SPEEDS_MPS)
def test_mapped_headway_is_realised_with_nonlinear_jam_distance(speed: float) -> None:
    params = IDMParams(desired_speed_mps=PILOT_DESIRED_SPEED_MPS, jam_distance_nonlinear_m=3.0)
    rel = speed / PILOT_DESIRED_SPEED_MPS
    expected = (speed * 1.5 * math.sqrt(1 - rel**4) - 2.0 - 3.0 * math.sqrt(rel)) / speed
    idm_t = idm_time_headway_for(1.5, speed, params)
    assert idm_t == pytest.approx(expected, rel=1e-12)
    assert realised_time_headway_s(idm_t, speed, params) == pytest.approx(1.5, rel=1e-12)


@pytest.mark.parametrize(
    ("speeds", "headways", "message"),
    [
        ([], [], "band_speeds_mps (shape (0,)) and headways_s (shape (0,)) must be non-empty 1-D "
                 "arrays of the same length"),
        ([[25.0, 30.0]], [[1.0, 2.0]], "band_speeds_mps (shape (1, 2)) and headways_s "
                                       "(shape (1, 2)) must be non-empty 1-D arrays of the same length"),
        (25.0, 1.0, "band_speeds_mps (shape ()) and headways_s (shape ()) must be non-empty 1-D "
                    "arrays of the same length"),
        # Integer input is reported as the floats it is read as.
        ([30, 25], [1, 2], "band_speeds_mps = [30.0, 25.0] must be finite and strictly increasing"),
        ([25, 25], [1, 2], "band_speeds_mps = [25.0, 25.0] must be finite and strictly increasing"),
        ([25, 30], [1, 0], "headways_s = [1.0, 0.0] must be finite and in (0, inf) s"),
    ],
)
def test_each_band_error_is_one_exact_line(speeds, headways, message: str) -> None:
    with pytest.raises(ConfigError, match=_exactly(message)):
        interpolate_headway(speeds, headways, 26.0)


def test_band_edge_cases_that_are_valid() -> None:
    # Bands 0.5 m/s apart are strictly increasing; one band is a constant headway.
    assert interpolate_headway([25.0, 25.5], [1.0, 2.0], 25.25) == pytest.approx(1.5)
    for speed in (0.0, 25.0, 40.0):
        assert interpolate_headway([25.0], [1.2], speed) == 1.2
        assert PersonalHeadway((25.0,), (1.2,)).at(speed) == 1.2


def test_personal_headway_errors_and_stored_types() -> None:
    message = ("band_speeds_mps (shape (0,)) and headways_s (shape (0,)) must be non-empty 1-D "
               "arrays of the same length")
    with pytest.raises(ConfigError, match=_exactly(message)):
        PersonalHeadway((), ())
    headway = PersonalHeadway([25, 30], [1, 2])  # type: ignore[arg-type]
    assert headway.band_speeds_mps == (25.0, 30.0) and headway.headways_s == (1.0, 2.0)
    for stored in (headway.band_speeds_mps, headway.headways_s):
        assert type(stored) is tuple and all(type(x) is float for x in stored)
    assert headway == PersonalHeadway((25.0, 30.0), (1.0, 2.0))
    assert hash(headway) == hash(PersonalHeadway((25.0, 30.0), (1.0, 2.0)))


def test_delta_four_is_two_squarings_as_a_scalar_or_inside_an_array() -> None:
    rng = np.random.default_rng(0)
    v, v0 = rng.uniform(0.0, 20.0, 2000), rng.uniform(20.0, 40.0, 2000)  # below v0: no clip
    rel = v / v0
    free_road = (v, np.inf, 0.0, v0, 1.2, 1.0, 2.0)  # gap inf: only the free-road term is left
    scalar = idm_acceleration_array(*free_road, 4.0, 2.0, 0.0)
    np.testing.assert_array_equal(scalar, 1.0 * (1.0 - np.square(np.square(rel)) - 0.0))
    np.testing.assert_array_equal(idm_acceleration_array(*free_road, np.full(2000, 4.0), 2.0, 0.0), scalar)
    mixed = np.where(np.arange(2000) % 2 == 0, 4.0, 3.5)  # chosen per element
    out = idm_acceleration_array(*free_road, mixed, 2.0, 0.0)
    np.testing.assert_array_equal(out[::2], scalar[::2])
    np.testing.assert_array_equal(out[1::2], 1.0 * (1.0 - np.power(rel[1::2], 3.5) - 0.0))
    assert idm_acceleration_array(v[7], np.inf, 0.0, v0[7], 1.2, 1.0, 2.0, 4.0, 2.0, 0.0) == scalar[7]


def test_interpolation_is_numpys_interp_bit_for_bit() -> None:
    # The one interpolation (one driver or one row per copy) does np.interp's arithmetic.
    rng = np.random.default_rng(4)
    bands = np.array([25.0, 100 / 3.6, 110 / 3.6, 120 / 3.6])
    headways = rng.uniform(0.5, 3.0, 4)
    speeds = np.concatenate([rng.uniform(20.0, 40.0, 2000), bands, [0.0, 1e3, 25.0 - 1e-12]])
    np.testing.assert_array_equal(interpolate_headway(bands, headways, speeds), np.interp(speeds, bands, headways))
    rows = rng.uniform(0.5, 3.0, (speeds.size, 4))
    expected = [np.interp(v, bands, row) for v, row in zip(speeds, rows)]
    np.testing.assert_array_equal(interpolate_headway(bands, rows, speeds), expected)
    assert np.isnan(interpolate_headway(bands, headways, np.nan))


def test_personal_headway_per_copy() -> None:
    drivers = [{90: 1.5, 100: 1.1, 110: 0.85, 120: 1.25}, {120: 2.0, 90: 1.0, 100: 1.2, 110: 1.4}]
    population = PersonalHeadway.from_kph(drivers)
    assert population.copies == 2 and PersonalHeadway.from_kph(drivers[0]).copies is None
    assert population.headways_s == ((1.5, 1.1, 0.85, 1.25), (1.0, 1.2, 1.4, 2.0))
    speeds = np.array([95 * KMH, 130 * KMH])
    np.testing.assert_array_equal(population.at(speeds), [PersonalHeadway.from_kph(d).at(v)
                                                           for d, v in zip(drivers, speeds)])
    np.testing.assert_array_equal(population.at(95 * KMH), [(1.5 + 1.1) / 2, (1.0 + 1.2) / 2])
    assert hash(population) == hash(PersonalHeadway.from_kph(drivers))
    # Copies with their own bands: each row interpolates its own, as a driver alone.
    mixed = PersonalHeadway.from_kph([drivers[0], {90: 1.0, 100: 1.2}, {110: 1.7}])
    speeds = np.array([95 * KMH, 130 * KMH, 60 * KMH])
    np.testing.assert_array_equal(mixed.at(speeds), [1.3, 1.2, 1.7])
    np.testing.assert_array_equal(mixed.rows([2, 0]).at(speeds[:2]), [1.7, 1.25])
    np.testing.assert_array_equal(PersonalHeadway.from_kph(drivers[1]).rows([0, 0, 0]).at(speeds),
                                  [PersonalHeadway.from_kph(drivers[1]).at(v) for v in speeds])
    with pytest.raises(ConfigError, match="give one mapping or a non-empty sequence"):
        PersonalHeadway.from_kph([])
    with pytest.raises(ConfigError, match=r"headways_s = \[\[1.0, 2.0\], \[1.0, 0.0\]\] must be finite and in"):
        PersonalHeadway((25.0, 30.0), ((1.0, 2.0), (1.0, 0.0)))
