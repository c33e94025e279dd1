"""hwp_env.plausibility: every check at its thresholds, with its exact one-line message."""

from __future__ import annotations

import re

import numpy as np
import pytest

from hwp_env.errors import ConfigError, DataFormatError
from hwp_env.messages import cut, echo, plural, require_utf8, show_path
from hwp_env.plausibility import (
    ACCELERATION,
    DRIVE_SAMPLING,
    ECG_SAMPLING,
    GAP,
    GAZE_SAMPLING,
    HRV_MIN_CYCLES,
    LATERAL_OFFSET,
    MIN_RR_SD_MS,
    PAIR_SAMPLING,
    RR_INTERVAL,
    SPEED,
    Quantity,
    Sampling,
    band_min_segment_s,
    check_derivative,
    check_range,
    check_sampling,
    check_screen_coordinates,
    check_series,
    check_unit,
    check_varies,
)


def _raises(message: str):
    return pytest.raises(DataFormatError, match=f"^{re.escape(message)}$")


# -- the documented thresholds --------------------------------------------------------


def test_documented_thresholds():
    assert (SPEED.low, SPEED.high, SPEED.unit) == (0.0, 70.0, "m/s")
    assert (GAP.low, GAP.high) == (0.0, 1000.0)
    assert (LATERAL_OFFSET.low, LATERAL_OFFSET.high) == (-8.0, 8.0)
    assert (ACCELERATION.low, ACCELERATION.high) == (-15.0, 15.0)
    assert (RR_INTERVAL.low, RR_INTERVAL.high, RR_INTERVAL.unit) == (250.0, 2500.0, "ms")
    assert dict(SPEED.mistakes) == {"km/h": 3.6, "cm/s": 100.0}
    assert dict(RR_INTERVAL.mistakes) == {"s": 0.001, "us": 1000.0}
    assert (DRIVE_SAMPLING.min_hz, DRIVE_SAMPLING.max_hz, DRIVE_SAMPLING.min_duration_s) == (1.0, 1000.0, 10.0)
    assert (GAZE_SAMPLING.min_hz, GAZE_SAMPLING.max_hz, GAZE_SAMPLING.min_duration_s) == (10.0, 2000.0, 0.0)
    assert (PAIR_SAMPLING.min_hz, PAIR_SAMPLING.max_hz) == (1.0, 1000.0)
    assert (ECG_SAMPLING.min_hz, ECG_SAMPLING.max_hz, ECG_SAMPLING.min_duration_s) == (100.0, 10000.0, 2.0)
    assert (MIN_RR_SD_MS, HRV_MIN_CYCLES) == (1.0, 2.0)


# -- check_range ----------------------------------------------------------------------


def test_range_accepts_its_boundaries_and_nan():
    values = np.array([0.0, np.nan, 70.0])
    assert check_range(values, SPEED, where="f", column="v") is not None
    np.testing.assert_array_equal(check_range(values, SPEED, where="f", column="v"), values)


def test_range_names_row_value_and_likely_unit():
    kmh = np.array([90.0, 100.0, 120.0])  # every value / 3.6 is a plausible speed
    with _raises("d.csv: column 'ego_speed_mps', row 2: 90 m/s is above the plausible 0 to 70 m/s (252 km/h, "
                 "faster than road traffic); the column looks like km/h: divide it by 3.6 to get m/s"):
        check_range(kmh, SPEED, where="d.csv", column="ego_speed_mps")
    with _raises("d.csv: column 'v', row 5: 70.5 m/s is above the plausible 0 to 70 m/s (252 km/h, faster than "
                 "road traffic); the column looks like km/h: divide it by 3.6 to get m/s"):
        check_range(np.array([30.0, 70.5]), SPEED, where="d.csv", column="v", first_row=4)


def test_range_below_low_gives_the_low_reason_and_no_unit_when_none_fits():
    with _raises("f: column 'gap_m', row 3: -0.001 m is below the plausible 0 to 1000 m (a negative gap means the "
                 "cars overlap: a collision, or leader and follower swapped); check the column's unit (m)"):
        check_range(np.array([5.0, -0.001]), GAP, where="f", column="gap_m")
    with _raises("f: column 'gap_m', row 2: 1e+300 m is above the plausible 0 to 1000 m (no driver follows a "
                 "leader 1 km ahead); check the column's unit (m)"):
        check_range(np.array([1e300, 40.0]), GAP, where="f", column="gap_m")


def test_likely_unit_needs_every_value_in_range_and_tries_mistakes_in_order():
    assert SPEED.likely_unit(np.array([90.0, 120.0])) == ("km/h", 3.6)
    assert SPEED.likely_unit(np.array([90.0, 5000.0])) == ("cm/s", 100.0)  # 5000 / 3.6 > 70
    assert SPEED.likely_unit(np.array([90.0, 1e9])) is None
    assert SPEED.likely_unit(np.array([np.nan])) is None
    assert SPEED.likely_unit(np.array([252.0, np.nan])) == ("km/h", 3.6)  # 70 m/s exactly, NaN ignored
    assert RR_INTERVAL.likely_unit(np.array([0.25, 2.5])) == ("s", 0.001)
    assert Quantity("m", 0.0, 1.0, "r", "l").likely_unit(np.array([5.0])) is None


def test_lateral_offsets_in_cm():
    with _raises("f: column 'y', row 2: 50 m is above the plausible -8 to 8 m (two lane widths from the lane "
                 "centre); the column looks like cm: divide it by 100 to get m"):
        check_range(np.array([50.0, -20.0]), LATERAL_OFFSET, where="f", column="y")
    with _raises("f: column 'y', row 2: -8.5 m is below the plausible -8 to 8 m (two lane widths from the lane "
                 "centre); the column looks like cm: divide it by 100 to get m"):
        check_range(np.array([-8.5]), LATERAL_OFFSET, where="f", column="y")


# -- check_unit -----------------------------------------------------------------------


def test_unit_refuses_a_median_outside_the_range():
    with _raises("rr.csv: column 'rr_ms': the median 0.8 ms is outside the plausible 250 to 2500 ms; the column "
                 "looks like s: multiply it by 1000 to get ms"):
        check_unit(np.array([0.8, 0.79, 3000.0]), RR_INTERVAL, where="rr.csv", column="rr_ms")
    with _raises("f: column 'rr_ms': the median 5e+06 ms is outside the plausible 250 to 2500 ms; give the values "
                 "in ms"):
        check_unit(np.array([5e6]), RR_INTERVAL, where="f", column="rr_ms")
    with _raises("f: column 'rr_ms': the median 3000 ms is outside the plausible 250 to 2500 ms; give the values "
                 "in ms"):
        check_unit(np.array([3000.0, np.nan]), RR_INTERVAL, where="f", column="rr_ms")


def test_unit_accepts_a_plausible_median_with_artefacts_and_empty_input():
    check_unit(np.array([100.0, 800.0, 9000.0]), RR_INTERVAL, where="f", column="rr_ms")  # artefacts: not a unit
    check_unit(np.array([250.0]), RR_INTERVAL, where="f", column="rr_ms")
    check_unit(np.array([2500.0]), RR_INTERVAL, where="f", column="rr_ms")
    check_unit(np.array([np.nan]), RR_INTERVAL, where="f", column="rr_ms")


# -- check_sampling -------------------------------------------------------------------


def test_sampling_returns_the_rate_and_accepts_the_boundaries():
    assert check_sampling(np.arange(0.0, 20.0, 0.1), DRIVE_SAMPLING, where="f") == pytest.approx(10.0)
    assert check_sampling(np.arange(11.0), DRIVE_SAMPLING, where="f") == 1.0  # 1 Hz, 10 s: both limits
    exact = Sampling("x", 1.0, 1024.0, 0.0, "r")  # a step of 2**-10 s is exact in binary
    assert check_sampling(np.arange(2048) / 1024, exact, where="f") == 1024.0
    assert check_sampling(np.arange(3.0), Sampling("x", 1.0, 2.0, 2.0, "r"), where="f") == 1.0


def test_sampling_names_milliseconds():
    with _raises("d.csv: column 'time_s': the median step 20 s is 0.05 Hz, outside the plausible 1-1000 Hz of a "
                 "drive (simulators log at 1-1000 Hz and one following case lasts over 10 s); the times look like "
                 "milliseconds: divide them by 1000 to get seconds"):
        check_sampling(np.arange(0.0, 110000.0, 20.0), DRIVE_SAMPLING, where="d.csv")
    with _raises("g: column 't': the median step 40 s is 0.025 Hz, outside the plausible 10-2000 Hz of a gaze "
                 "recording (eye trackers sample at 10-2000 Hz); the times look like milliseconds: divide them by "
                 "1000 to get seconds"):
        check_sampling(np.arange(0.0, 480.0, 40.0), GAZE_SAMPLING, where="g", column="t")


def test_sampling_too_fast_or_too_slow_without_a_unit():
    with _raises("f: column 'time_s': the median step 0.0001 s is 10000 Hz, outside the plausible 1-1000 Hz of a "
                 "drive (simulators log at 1-1000 Hz and one following case lasts over 10 s); check that the times "
                 "are in seconds"):
        check_sampling(np.arange(0, 200000) * 1e-4, DRIVE_SAMPLING, where="f")
    with _raises("f: column 'time_s': the median step 2000 s is 0.0005 Hz, outside the plausible 1-1000 Hz of a "
                 "drive (simulators log at 1-1000 Hz and one following case lasts over 10 s); check that the times "
                 "are in seconds"):
        check_sampling(np.array([0.0, 2000.0, 4000.0]), DRIVE_SAMPLING, where="f")


def test_sampling_refuses_short_single_and_repeated_times():
    with _raises("f: column 'time_s': the drive lasts 0.9 s (10 rows); a drive needs at least 10 s (simulators "
                 "log at 1-1000 Hz and one following case lasts over 10 s); pass the whole recording"):
        check_sampling(np.arange(10) * 0.1, DRIVE_SAMPLING, where="f")
    with _raises("f: column 'time_s': the drive has 1 row; it needs samples at 1-1000 Hz (simulators log at "
                 "1-1000 Hz and one following case lasts over 10 s)"):
        check_sampling(np.array([3.0]), DRIVE_SAMPLING, where="f")
    with _raises("f: column 'time_s': most time steps are 0 s (repeated times); give each sample its own time in "
                 "seconds"):
        check_sampling(np.array([0.0, 0.0, 0.0, 1.0]), GAZE_SAMPLING, where="f")


# -- check_derivative -----------------------------------------------------------------


T = np.arange(0.0, 10.0, 0.1)
V = 25.0 + np.sin(T)
X = np.concatenate([[0.0], np.cumsum(0.5 * (V[1:] + V[:-1]) * np.diff(T))])


def test_derivative_accepts_consistent_speeds_and_a_jump():
    check_derivative(T, X, V, where="f", position_column="x", rate_column="v")
    jumped = X.copy()
    jumped[50:] += 80.0  # a new leader: one step off, the median unmoved
    check_derivative(T, jumped, V, where="f", position_column="x", rate_column="v")
    check_derivative(T, X, V * 1.39, where="f", position_column="x", rate_column="v")  # inside the tolerance
    check_derivative(T, X, V / 1.39, where="f", position_column="x", rate_column="v")


@pytest.mark.parametrize(("factor", "hint"), [
    (3.6, "'v' looks like km/h: divide it by 3.6 to get m/s"),
    (2.237, "'v' looks like mph: divide it by 2.237 to get m/s"),
    (1000.0, "the times look like milliseconds (or the positions like km): give seconds and metres"),
    (1.5, "give 'v' in m/s and the positions in m over time in s"),
    (-1.0, "they run in opposite directions: check the columns' signs and that leader and follower are not "
           "swapped"),
])
def test_derivative_names_the_likely_mistake(factor, hint):
    with pytest.raises(DataFormatError) as err:
        check_derivative(T, X, V * factor, where="f.csv", position_column="x", rate_column="v")
    message = str(err.value)
    assert message.startswith(f"f.csv: column 'v' is {1 / (1 / factor):.3g} times the derivative of 'x' (median "
                              "over 99 steps; row ")
    assert message.endswith(f"); {hint}")


def test_derivative_message_row_and_values():
    t = np.arange(0.0, 2.0, 0.1)
    x = 20.0 * t
    v = np.full(t.size, 72.0)
    with _raises("f: column 'v' is 3.6 times the derivative of 'x' (median over 19 steps; row 3: 72 m/s against "
                 "20 m/s); 'v' looks like km/h: divide it by 3.6 to get m/s"):
        check_derivative(t, x, v, where="f", position_column="x", rate_column="v", first_row=3)


def test_derivative_skips_too_few_or_slow_steps():
    t = np.arange(10.0)
    check_derivative(t, t * 20.0, np.full(10, 72.0), where="f", position_column="x", rate_column="v")  # 9 steps
    with pytest.raises(DataFormatError):
        check_derivative(np.arange(11.0), np.arange(11.0) * 20, np.full(11, 72.0), where="f", position_column="x",
                         rate_column="v")
    slow = np.full(100, 0.5)  # |rate| must exceed min_rate
    check_derivative(T, T * 5.0, slow, where="f", position_column="x", rate_column="v")
    with pytest.raises(DataFormatError):
        check_derivative(T, T * 5.0, slow, where="f", position_column="x", rate_column="v", min_rate=0.4)
    nan_rate = np.full(100, np.nan)
    check_derivative(T, X, nan_rate, where="f", position_column="x", rate_column="v")
    check_derivative(T, X, V * 3.6, where="f", position_column="x", rate_column="v", tolerance=4.0)
    check_derivative(T, X, V * 3.6, where="f", position_column="x", rate_column="v", min_steps=100)


def test_derivative_of_huge_values_warns_nothing():
    huge = X.copy()
    huge[40] = 1e308
    with np.errstate(all="raise"):
        check_derivative(T, huge, V, where="f", position_column="x", rate_column="v")


# -- check_series, check_varies -------------------------------------------------------


def test_series_refuses_strings_and_tables():
    np.testing.assert_array_equal(check_series([1, 2, 3], where="f", what="values"), [1.0, 2.0, 3.0])
    assert check_series(np.array([True, False]), where="f", what="v").dtype == float
    with _raises("f: the R-R intervals are not numbers (found str96 values); give one number per value"):
        check_series(np.array(["800", "8"]), where="f", what="R-R intervals")
    with _raises("f: the R-R intervals must be one series (1-D), got shape 2x3; pass one column"):
        check_series(np.ones((2, 3)), where="f", what="R-R intervals")
    np.testing.assert_array_equal(check_series(np.ones((3, 1)), where="f", what="v"), [1.0, 1.0, 1.0])
    with _raises("f: the v must be one series (1-D), got shape 1x3; pass one column"):
        check_series(np.ones((1, 3)), where="f", what="v")
    with _raises("f: the v must be one series (1-D), got shape 3x1x1; pass one column"):
        check_series(np.ones((3, 1, 1)), where="f", what="v")
    with _raises("f: the v must be one series (1-D), got shape ; pass one column"):
        check_series(np.float64(3.0), where="f", what="v")


def test_varies():
    check_varies(np.array([800.0, 802.0]), 1.0, where="f", what="R-R intervals", unit="ms", reason="r")
    check_varies(np.array([799.0, 801.0]), 1.0, where="f", what="R-R intervals", unit="ms", reason="r")  # sd 1
    with _raises("f: the R-R intervals are constant (standard deviation 0.5 ms, below 1 ms: hearts vary); pass "
                 "the recorded series"):
        check_varies(np.array([800.0, 801.0]), 1.0, where="f", what="R-R intervals", unit="ms", reason="hearts vary")
    with _raises("f: the x are constant (standard deviation nan s, below 1 s: r); pass the recorded series"):
        check_varies(np.array([np.nan]), 1.0, where="f", what="x", unit="s", reason="r")


# -- HRV band length ------------------------------------------------------------------


def test_band_min_segment():
    assert band_min_segment_s((0.0, 0.08)) == pytest.approx(50.0)
    assert band_min_segment_s((0.04, 0.15)) == pytest.approx(50.0)
    assert band_min_segment_s((0.15, 0.5)) == pytest.approx(2.0 / 0.15)


# -- check_screen_coordinates ---------------------------------------------------------


def test_screen_coordinates():
    x, y = np.array([0.0, 960.0, np.nan, 1919.0]), np.array([0.0, 540.0, np.nan, 1079.0])
    check_screen_coordinates(x, y, 1920, 1080, where="g")
    check_screen_coordinates(np.array([-960.0, 2880.0]), np.array([-540.0, 1620.0]), 1920, 1080, where="g")
    check_screen_coordinates(np.array([np.nan]), np.array([np.nan]), 1920, 1080, where="g")
    check_screen_coordinates(np.array([0.5, 1.0]), np.array([0.5, 0.0]), 10, 10, where="g")  # a 10 px screen
    with _raises("g: columns 'x_px', 'y_px': every coordinate lies within 0-1; they look normalised: multiply x "
                 "by 1920 and y by 1080 to get pixels of the layout's 1920 x 1080 screen"):
        check_screen_coordinates(np.array([0.0, 0.5, 1.0]), np.array([1.0, 0.2, 0.0]), 1920, 1080, where="g")
    with _raises("g: column 'x_px', row 3: 2881 px is more than half a screen beyond the layout's 1920 x 1080 px "
                 "screen; give screen pixels (or pass the tracker's screen with --layout)"):
        check_screen_coordinates(np.array([5.0, 2881.0]), np.array([5.0, 5.0]), 1920, 1080, where="g")
    with _raises("g: column 'y_px', row 2: -541 px is more than half a screen beyond the layout's 1920 x 1080 px "
                 "screen; give screen pixels (or pass the tracker's screen with --layout)"):
        check_screen_coordinates(np.array([5.0, 5.0]), np.array([-541.0, 5.0]), 1920, 1080, where="g")
    with pytest.raises(DataFormatError, match=r"row 2: -961 px"):
        check_screen_coordinates(np.array([-961.0]), np.array([5.0]), 1920, 1080, where="g")
    with pytest.raises(DataFormatError, match=r"column 'y_px', row 2: 1621 px"):
        check_screen_coordinates(np.array([5.0]), np.array([1621.0]), 1920, 1080, where="g")
    with pytest.raises(DataFormatError, match=r"look normalised"):
        check_screen_coordinates(np.array([0.5]), np.array([0.5]), 11, 11, where="g")
    check_screen_coordinates(np.array([0.5, 1.5]), np.array([0.5, 0.5]), 1920, 1080, where="g")  # 1.5 px: pixels
    check_screen_coordinates(np.array([0.5, 0.5]), np.array([0.5, -0.5]), 1920, 1080, where="g")


# -- hwp_env.messages -----------------------------------------------------------------


def test_messages():
    assert (plural(1, "driver"), plural(0, "driver"), plural(2, "driver")) == ("1 driver", "0 drivers", "2 drivers")
    assert plural(3, "analysis", "analyses") == "3 analyses"
    assert plural(1, "analysis", "analyses") == "1 analysis"
    assert echo("abc") == "'abc'"
    assert echo("a\x00b") == "'a\\x00b'"
    assert echo("x" * 58) == "'" + "x" * 58 + "'"  # 60 characters with the quotes: kept whole
    assert echo("x" * 59) == "'" + "x" * 59 + "... (59 characters)"
    assert echo("x" * 1200, limit=10) == "'xxxxxxxxx... (1200 characters)"
    assert echo("dr\udcffive") == "'dr\\\\xffive'"
    assert cut("a, b\x01") == "a, b\\x01"
    assert cut("it's \"x\"\n") == "it's \"x\"\\n"
    assert cut("y" * 120) == "y" * 120
    assert cut("y" * 121) == "y" * 120 + "... (121 characters)"
    assert cut("y" * 30, limit=5) == "yyyyy... (30 characters)"
    assert show_path("dr\udcffive.csv") == "dr\\xffive.csv"
    assert show_path("plain.csv") == "plain.csv"
    require_utf8("plain", "driver id", "pass --driver-id")
    with pytest.raises(ConfigError, match=r"^driver id 'dr\\xffive' is not valid UTF-8 \(a name in another "
                                          r"encoding\?\); pass --driver-id$"):
        require_utf8("dr\udcffive", "driver id", "pass --driver-id")


# -- edges found by mutation testing ---------------------------------------------------


def test_missing_values_given_as_none_are_no_values():
    np.testing.assert_array_equal(check_range([None, 30], SPEED, where="f", column="v"), [np.nan, 30.0])
    check_unit([None, 800], RR_INTERVAL, where="f", column="rr_ms")
    with pytest.raises(DataFormatError, match=r"the median 0.8 ms"):
        check_unit([None, 0.8], RR_INTERVAL, where="f", column="rr_ms")
    rate = [None, *V[1:]]
    check_derivative(list(T), list(X), rate, where="f", position_column="x", rate_column="v")
    with pytest.raises(DataFormatError, match=r"3.6 times"):
        check_derivative(list(T), list(X), [None, *(3.6 * V[1:])], where="f", position_column="x", rate_column="v")
    with pytest.raises(DataFormatError, match=r"look normalised"):
        check_screen_coordinates([None, 0.5], [None, 0.5], 1920, 1080, where="g")
    with pytest.raises(DataFormatError, match=r"row 3: 5000 px"):
        check_screen_coordinates([None, 5000], [None, 5.0], 1920, 1080, where="g")
    with pytest.raises(DataFormatError, match=r"column 'y_px', row 3: 5000 px"):
        check_screen_coordinates([None, 5.0], [None, 5000], 1920, 1080, where="g")


def test_a_factor_over_one_divides_and_under_one_multiplies():
    quantity = Quantity("m", 0.0, 1.0, "high", "low", (("x", 1.5),))
    with _raises("f: column 'c', row 2: 1.2 m is above the plausible 0 to 1 m (high); the column looks like x: "
                 "divide it by 1.5 to get m"):
        check_range(np.array([1.2]), quantity, where="f", column="c")


def test_sampling_edges():
    assert check_sampling(np.array([0.0, 1.0]), Sampling("x", 0.5, 2.0, 0.0, "r"), where="f") == 1.0  # 2 rows
    with _raises("f: column 'time_s': the drive lasts 9 s (10 rows); a drive needs at least 10 s (simulators log "
                 "at 1-1000 Hz and one following case lasts over 10 s); pass the whole recording"):
        check_sampling(np.arange(100.0, 110.0), DRIVE_SAMPLING, where="f")  # a clock that does not start at 0
    two_hz = Sampling("x", 1.0, 2.0, 0.0, "r")
    with pytest.raises(DataFormatError, match=r"0.002 Hz, .*; the times look like milliseconds"):
        check_sampling(np.array([0.0, 500.0, 1000.0]), two_hz, where="f")  # 1000 x rate = the top rate
    with pytest.raises(DataFormatError, match=r"0.001 Hz, .*; the times look like milliseconds"):
        check_sampling(np.array([0.0, 1000.0, 2000.0]), two_hz, where="f")  # 1000 x rate = the lowest rate
    with pytest.raises(DataFormatError, match=r"; check that the times are in seconds$"):
        check_sampling(np.array([0.0, 2000.0, 4000.0]), two_hz, where="f")


def test_derivative_edges():
    slow = np.full(T.size, 1.0)  # 1 m/s: above the default 0.5 m/s, so checked
    with pytest.raises(DataFormatError, match=r"0.278 times"):
        check_derivative(T, T * 3.6, slow, where="f", position_column="x", rate_column="v")
    t = np.arange(0.0, 2.0, 0.1)
    check_derivative(t, 20.0 * t, np.full(t.size, 10.0), where="f", position_column="x", rate_column="v",
                     tolerance=2.0)  # ratio exactly 2
    check_derivative(t, 20.0 * t, np.full(t.size, 40.0), where="f", position_column="x", rate_column="v",
                     tolerance=2.0)  # ratio exactly 1/2
    x = 20.0 * t
    x[1] = 0.0  # the first step is not typical: the message names a typical one
    with _raises("f: column 'v' is 3.6 times the derivative of 'x' (median over 19 steps; row 7: 72 m/s against "
                 "20 m/s); 'v' looks like km/h: divide it by 3.6 to get m/s"):
        check_derivative(t, x, np.full(t.size, 72.0), where="f", position_column="x", rate_column="v")
    with _raises("f: column 'v' is inf times the derivative of 'x' (median over 19 steps; row 2: 25 m/s against "
                 "0 m/s); they run in opposite directions: check the columns' signs and that leader and follower "
                 "are not swapped"):
        check_derivative(t, np.zeros(t.size), np.full(t.size, 25.0), where="f", position_column="x",
                         rate_column="v")


def test_derivative_with_repeated_times_and_gaps_warns_nothing():
    t, x, v = T.copy(), X.copy(), V.copy()
    t[20], x[20] = t[19], x[19]  # a repeated sample: 0/0
    t[60] = t[59]  # a repeated time: x/0
    x[30], v[40] = np.nan, np.nan
    with np.errstate(all="raise"):
        check_derivative(t, x, v, where="f", position_column="x", rate_column="v")


def test_series_kinds():
    for values in (np.array([1, 2], dtype=np.uint8), np.array([1, 2], dtype=np.int64), np.array([True, False]),
                   np.array([1.0, 2.0], dtype=np.float32)):
        assert check_series(values, where="f", what="v").dtype == np.float64
    for values in (np.array([1 + 2j]), np.array(["1"]), np.array([b"1"]), np.array([None], dtype=object)):
        with pytest.raises(DataFormatError, match=r"are not numbers"):
            check_series(values, where="f", what="v")


def test_screen_coordinates_need_both():
    # a sample counts where both coordinates are given: the normalised test ignores the others
    with pytest.raises(DataFormatError, match=r"look normalised"):
        check_screen_coordinates(np.array([0.5, 0.2]), np.array([0.5, np.nan]), 1920, 1080, where="g")
    check_screen_coordinates(np.array([np.nan, 5.0]), np.array([0.5, np.nan]), 1920, 1080, where="g")


def test_messages_of_non_utf8_names():
    assert cut("dr\udcffive") == "dr\\xffive"  # as show_path prints it
    assert echo("a\udcff") == "'a\\\\xff'"


def test_derivative_names_positions_in_cm():
    with pytest.raises(DataFormatError, match=r"column 'v' is 0.01 times the derivative of 'x' .*; 'x' looks like "
                                              r"cm: divide it by 100 to get m$"):
        check_derivative(T, X * 100.0, V, where="f", position_column="x", rate_column="v")


def test_derivative_lets_a_range_explain_an_unnamed_mismatch():
    def explain():
        raise DataFormatError("out of range")

    with _raises("out of range"):  # an odd factor
        check_derivative(T, X, V * 1.5, where="f", position_column="x", rate_column="v", explain=explain)
    with _raises("out of range"):  # the wrong sign
        check_derivative(T, X, -V, where="f", position_column="x", rate_column="v", explain=explain)
    for factor in (3.6, 2.237, 1000.0):  # a named unit is the better message
        with pytest.raises(DataFormatError, match=r"times the derivative"):
            check_derivative(T, X, V * factor, where="f", position_column="x", rate_column="v", explain=explain)
    with pytest.raises(DataFormatError, match=r"looks like cm"):
        check_derivative(T, X * 100.0, V, where="f", position_column="x", rate_column="v", explain=explain)
    calls = []
    check_derivative(T, X, V, where="f", position_column="x", rate_column="v", explain=lambda: calls.append(1))
    with pytest.raises(DataFormatError, match=r"1.5 times"):  # explain found nothing: the mismatch stands
        check_derivative(T, X, V * 1.5, where="f", position_column="x", rate_column="v",
                         explain=lambda: calls.append(1))
    assert calls == [1]


def test_derivative_zero_ratio_is_explained_and_odd_position_factors_are_not_named():
    def explain():
        raise DataFormatError("out of range")

    t = np.arange(0.0, 2.0, 0.1)
    with _raises("out of range"):  # a position that never moves: ratio 0
        check_derivative(t, np.zeros(t.size), np.full(t.size, 25.0), where="f", position_column="x",
                         rate_column="v", explain=explain)
    with pytest.raises(DataFormatError, match=r"0.02 times .*; give 'v' in m/s and the positions in m over time in "
                                              r"s$"):
        check_derivative(T, X * 50.0, V, where="f", position_column="x", rate_column="v")
