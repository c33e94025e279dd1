from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.lateral import (
    LateralReference,
    delay_samples,
    lateral_reference_trajectory,
    safe_lateral_bound_m,
)
from hwp_env.errors import ConfigError, DataFormatError

TS = 0.02


def _leader_weave(n: int = 400, amplitude_m: float = 0.4) -> np.ndarray:
    """A smooth lateral weave of the leader, starting at 0.1 m (non-zero baseline)."""
    t = np.arange(n) * TS
    return 0.1 + amplitude_m * np.sin(2 * np.pi * 0.3 * t)


def _online(ref: LateralReference, leader: np.ndarray) -> np.ndarray:
    """One reference (a batch of one) fed ``leader`` sample by sample."""
    return np.array([ref.update(float(y))[0] for y in leader])


def test_safe_bound_paper_example() -> None:
    assert safe_lateral_bound_m(3.75, 2.1) == pytest.approx(0.625)
    assert safe_lateral_bound_m(3.75, 2.1, margin_m=0.0) == pytest.approx(0.825)


def test_safe_bound_errors() -> None:
    with pytest.raises(ConfigError, match=r"vehicle does not fit: lane_width_m = 2.5 m"):
        safe_lateral_bound_m(2.5, 2.1)
    with pytest.raises(ConfigError, match=r"lane_width_m = -3.75 is out of range \(0, inf\) m"):
        safe_lateral_bound_m(-3.75, 2.1)
    with pytest.raises(ConfigError, match=r"vehicle_width_m = 0.0 is out of range"):
        safe_lateral_bound_m(3.75, 0.0)
    with pytest.raises(ConfigError, match=r"margin_m = -0.1 is out of range \[0, inf\) m"):
        safe_lateral_bound_m(3.75, 2.1, margin_m=-0.1)
    with pytest.raises(ConfigError, match=r"lane_width_m = nan must be finite"):
        safe_lateral_bound_m(float("nan"), 2.1)


def test_delay_rounding() -> None:
    assert delay_samples(0.5, TS) == 25
    assert delay_samples(1.03, TS) == 52  # 51.5 rounds half up
    assert delay_samples(1.293, TS) == 65
    assert delay_samples(0.0, TS) == 0
    np.testing.assert_array_equal(delay_samples([0.01, 0.029], TS), [1, 1])


def test_full_following_shifts_by_exact_delay() -> None:
    leader = _leader_weave()
    out = lateral_reference_trajectory(leader, 1.0, 0.5, bound_m=0.625)
    d = 25
    np.testing.assert_allclose(out[d:], leader[:-d] - leader[0], atol=1e-12)
    np.testing.assert_array_equal(out[: d + 1], 0.0)


def test_half_gain_halves_and_opposite_mirrors() -> None:
    leader = _leader_weave()
    full = lateral_reference_trajectory(leader, 1.0, 0.5)
    np.testing.assert_allclose(lateral_reference_trajectory(leader, 0.5, 0.5), full / 2, atol=1e-12)
    np.testing.assert_allclose(lateral_reference_trajectory(leader, -1.0, 0.5), -full, atol=1e-12)


def test_initial_offset_and_recursion_definition() -> None:
    leader = _leader_weave(200)
    alpha, d, y0 = 0.7, 10, 0.05
    out = lateral_reference_trajectory(leader, alpha, d * TS, initial_offset_m=y0)
    # Eq. 5 literally: y(k) = y(k-1) + alpha * dy_l(k - d), dy_l(j) = 0 for j < 1.
    expected = [y0]
    for k in range(1, len(leader)):
        j = k - d
        dy = leader[j] - leader[j - 1] if j >= 1 else 0.0
        expected.append(expected[-1] + alpha * dy)
    np.testing.assert_allclose(out, expected, atol=1e-12)


def test_batch_shapes_and_rows() -> None:
    leader = _leader_weave(100)
    alphas = np.array([0.0, 0.5, 1.0])
    taus = np.array([0.0, 0.2, 1.0])
    out = lateral_reference_trajectory(leader, alphas, taus, bound_m=0.3)
    assert out.shape == (3, 100)
    for row, (a, t) in enumerate(zip(alphas, taus)):
        single = lateral_reference_trajectory(leader, a, t, bound_m=0.3)
        np.testing.assert_array_equal(out[row], single)
    assert lateral_reference_trajectory(leader, alphas, 0.5).shape == (3, 100)
    assert lateral_reference_trajectory(leader, 0.5, 0.5).shape == (100,)
    assert lateral_reference_trajectory(np.array([]), alphas, 0.5).shape == (3, 0)


def test_no_windup_after_clipping() -> None:
    leader = np.concatenate([np.zeros(50), np.full(100, 0.9), np.zeros(100)])
    out = lateral_reference_trajectory(leader, 1.0, 0.0, bound_m=0.625)
    assert out.max() == pytest.approx(0.625)
    np.testing.assert_allclose(out[60:150], 0.625)
    np.testing.assert_allclose(out[150:], 0.0, atol=1e-12)
    ref = LateralReference(1.0, 0.0, bound_m=0.625)
    np.testing.assert_allclose(_online(ref, leader), out, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(
    leader=st.lists(st.floats(-5.0, 5.0), min_size=1, max_size=80),
    alpha=st.floats(-1.0, 1.0),
    tau=st.floats(0.0, 2.0),
    bound=st.floats(0.05, 1.0),
)
def test_bound_holds_for_any_input(
    leader: list[float], alpha: float, tau: float, bound: float
) -> None:
    out = lateral_reference_trajectory(np.array(leader), alpha, tau, bound_m=bound)
    assert np.all(np.abs(out) <= bound)
    ref = LateralReference(alpha, tau, bound_m=bound)
    online = [ref.update(y, leader_settled=(i % 7 != 3))[0] for i, y in enumerate(leader)]
    assert all(abs(y) <= bound for y in online)


@pytest.mark.parametrize(("alpha", "tau"), [(1.0, 0.5), (0.913, 1.03), (-0.6, 0.0), (0.0, 2.0)])
def test_online_equals_batch(alpha: float, tau: float) -> None:
    leader = _leader_weave(500, amplitude_m=0.8)  # large enough to hit the bound
    batch = lateral_reference_trajectory(leader, alpha, tau, bound_m=0.625, initial_offset_m=0.1)
    ref = LateralReference(alpha, tau, bound_m=0.625, initial_offset_m=0.1)
    np.testing.assert_allclose(_online(ref, leader), batch, atol=1e-12)
    ref.reset()
    np.testing.assert_allclose(_online(ref, leader), batch, atol=1e-12)


def test_lateral_speed_is_last_change_over_sample_time() -> None:
    ref = LateralReference(1.0, 0.0)
    assert ref.lateral_speed_mps == 0.0
    ref.update(0.0)
    ref.update(0.01)
    assert ref.lateral_speed_mps == pytest.approx(0.01 / TS)
    assert ref.offset_m == pytest.approx(0.01)


def test_returns_to_centre_at_bounded_speed_without_leader() -> None:
    ref = LateralReference(1.0, 0.0, return_speed_mps=0.3, return_accel_mps2=None)
    ref.update(0.0)
    ref.update(0.5)
    assert ref.offset_m == pytest.approx(0.5)
    values = [ref.update(None)[0] for _ in range(150)]
    steps = np.diff([0.5, *values])
    assert np.all(steps <= 0.0)
    assert np.all(np.abs(steps) <= 0.3 * TS + 1e-12)
    assert values[0] == pytest.approx(0.5 - 0.3 * TS)
    assert ref.lateral_speed_mps == 0.0
    assert values[-1] == 0.0  # reached after 0.5 / 0.3 s = 84 samples, then held
    assert not ref.tracking[0]


def test_unsettled_leader_is_ignored() -> None:
    ref = LateralReference(1.0, 0.0, return_speed_mps=0.3, return_accel_mps2=None)
    ref.update(0.0)
    ref.update(-0.4)
    out = [ref.update(y, leader_settled=False)[0] for y in (0.6, -0.6, 0.6)]
    np.testing.assert_allclose(out, [-0.4 + 0.006, -0.4 + 0.012, -0.4 + 0.018])


def test_default_return_is_smooth_bounded_in_speed_and_acceleration() -> None:
    ref = LateralReference(1.0, 0.0, return_speed_mps=0.3, return_accel_mps2=0.5)
    ref.update(0.0)
    for y in np.linspace(0.0, 0.5, 100):  # the leader drifts 0.5 m left at 0.25 m/s, then vanishes
        ref.update(float(y))
    values = np.array([ref.offset_m[0]] + [ref.update(None)[0] for _ in range(600)])
    speed = np.diff(values) / TS
    accel = np.diff(np.concatenate([[0.25], speed])) / TS
    assert np.all(np.abs(speed) <= 0.3 + 1e-9)
    assert np.all(np.abs(accel[1:]) <= 0.5 + 1e-6)  # the first sample leaves the leader's drift
    assert np.all(values >= 0.0) and values[-1] == 0.0  # reaches the centre without crossing it
    assert ref.lateral_speed_mps == 0.0


def test_new_leader_starts_fresh_history() -> None:
    ref = LateralReference(1.0, 0.2, return_speed_mps=0.3)  # d = 10
    for y in np.linspace(0.0, 0.4, 30):
        ref.update(float(y))
    ref.update(None)
    current = float(ref.offset_m[0])
    assert 0.0 < current < 0.4
    # The new leader sits at 0.3 m: its absolute offset is not a stimulus, only its motion.
    new_leader = np.concatenate([np.full(20, 0.3), 0.3 + np.linspace(0.0, 0.2, 30)])
    online = _online(ref, new_leader)
    expected = lateral_reference_trajectory(new_leader, 1.0, 0.2, initial_offset_m=current)
    np.testing.assert_allclose(online, expected, atol=1e-12)
    np.testing.assert_allclose(online[:30], current)


def test_reset_restores_initial_state() -> None:
    ref = LateralReference(0.5, 0.0, initial_offset_m=0.1)
    assert ref.offset_m == pytest.approx(0.1)
    ref.update(0.0)
    ref.update(0.4)
    ref.reset()
    assert (ref.offset_m[0], ref.lateral_speed_mps[0], ref.tracking[0]) == (0.1, 0.0, False)


def test_parameters_are_read_only() -> None:
    ref = LateralReference(0.5, 1.03)
    assert ref.n == 1 and ref.sample_time_s == 0.02
    for array, value in ((ref.alpha, 0.5), (ref.tau_s, 1.03), (ref.delay_samples, 52), (ref.bound_m, 0.625)):
        np.testing.assert_array_equal(array, [value])
    with pytest.raises(AttributeError):
        ref.alpha = 1.0  # type: ignore[misc]
    for array in (ref.alpha, ref.tau_s, ref.delay_samples, ref.bound_m, ref.offset_m, ref.lateral_speed_mps,
                  ref.tracking):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 0


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"alpha": 1.5}, r"alpha = 1.5 is out of range \[-1, 1\] \(dimensionless\)"),
        ({"alpha": float("nan")}, r"alpha = nan must be finite"),
        ({"tau_s": -0.1}, r"tau_s = -0.1 is out of range \[0, 2\] s"),
        ({"tau_s": 2.5}, r"tau_s = 2.5 is out of range \[0, 2\] s"),
        ({"sample_time_s": 0.0}, r"sample_time_s = 0.0 is out of range \(0, inf\) s"),
        ({"bound_m": 0.0}, r"bound_m = 0.0 is out of range \(0, inf\) m"),
        ({"return_speed_mps": -1.0}, r"return_speed_mps = -1.0 is out of range \(0, inf\) m/s"),
        ({"alpha": "1"}, r"alpha = '1' must be a real number"),
    ],
)
def test_reference_validation(kwargs: dict[str, object], pattern: str) -> None:
    args = {"alpha": 0.5, "tau_s": 0.5, **kwargs}
    with pytest.raises(ConfigError, match=pattern):
        LateralReference(**args)  # type: ignore[arg-type]


def test_nan_or_none_is_no_leader_and_inf_is_refused() -> None:
    ref, none = LateralReference(0.5, 0.5, initial_offset_m=0.3), LateralReference(0.5, 0.5, initial_offset_m=0.3)
    for _ in range(5):
        assert ref.update(float("nan"))[0] == none.update(None)[0] < 0.3
    with pytest.raises(DataFormatError, match=r"^leader_offset_m = inf must be finite \(NaN: no leader\)$"):
        ref.update(float("inf"))
    batch = LateralReference(0.5, 0.5, n=3)
    with pytest.raises(DataFormatError, match=r"^leader_offset_m\[2\] = -inf must be finite \(NaN: no leader\)$"):
        batch.update(np.array([0.0, np.nan, -np.inf]), np.ones(3, dtype=bool))


def test_trajectory_validation() -> None:
    leader = _leader_weave(10)
    with pytest.raises(DataFormatError, match=r"must be a 1-D array .* got shape \(2, 5\)"):
        lateral_reference_trajectory(leader.reshape(2, 5), 0.5, 0.5)
    with pytest.raises(DataFormatError, match=r"contains NaN or inf"):
        lateral_reference_trajectory(np.array([0.0, np.nan]), 0.5, 0.5)
    with pytest.raises(ConfigError, match=r"alpha = -1.2 is out of range"):
        lateral_reference_trajectory(leader, np.array([0.5, -1.2]), 0.5)
    with pytest.raises(ConfigError, match=r"tau_s = 3.0 is out of range"):
        lateral_reference_trajectory(leader, 0.5, np.array([0.5, 3.0]))
    with pytest.raises(ConfigError, match=r"do not broadcast together"):
        lateral_reference_trajectory(leader, np.zeros(3), np.zeros(2))
    with pytest.raises(ConfigError, match=r"must be scalars or 1-D arrays"):
        lateral_reference_trajectory(leader, np.zeros((2, 2)), 0.5)
    with pytest.raises(ConfigError, match=r"bound_m = -1.0 is out of range"):
        lateral_reference_trajectory(leader, 0.5, 0.5, bound_m=-1.0)
    with pytest.raises(ConfigError, match=r"sample_time_s = -0.02 is out of range"):
        lateral_reference_trajectory(leader, 0.5, 0.5, sample_time_s=-0.02)


def _message(call: Callable[[], object], error: type[Exception]) -> str:
    with pytest.raises(error) as excinfo:
        call()
    return str(excinfo.value)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((3.75, 0.0), "vehicle_width_m = 0.0 is out of range (0, inf) m"),
        (
            (2.5, 2.1, 0.25),
            "vehicle does not fit: lane_width_m = 2.5 m leaves no room for vehicle_width_m = 2.1 m "
            "with margin_m = 0.25 m on each side (need lane_width_m > 2.6 m)",
        ),
    ],
)
def test_safe_bound_whole_messages(args: tuple[float, ...], message: str) -> None:
    assert _message(lambda: safe_lateral_bound_m(*args), ConfigError) == message


def test_safe_bound_narrow_vehicle() -> None:
    # A 0.8 m motorcycle: any positive width is allowed, 3.75 / 2 - 0.2 - 0.4.
    assert safe_lateral_bound_m(3.75, 0.8) == pytest.approx(1.275)


@pytest.mark.parametrize(
    ("leader", "kwargs", "error", "message"),
    [
        (np.zeros((2, 5)), {}, DataFormatError,
         "leader_offset_m must be a 1-D array of offsets per sample, got shape (2, 5)"),
        ([0.0, np.inf], {}, DataFormatError, "leader_offset_m contains NaN or inf values"),
        ([0.0, None], {}, DataFormatError, "leader_offset_m contains NaN or inf values"),  # a missing sample
        ([0.0], {"alpha": 1.2}, ConfigError, "alpha = 1.2 is out of range [-1, 1] (dimensionless)"),
        ([0.0], {"alpha": [0.5, -1.2]}, ConfigError, "alpha = -1.2 is out of range [-1, 1] (dimensionless)"),
        ([0.0], {"tau_s": -0.1}, ConfigError, "tau_s = -0.1 is out of range [0, 2] s"),
        ([0.0], {"tau_s": [0.5, 3.0]}, ConfigError, "tau_s = 3.0 is out of range [0, 2] s"),
        ([0.0], {"alpha": np.zeros(3), "tau_s": np.zeros(2)}, ConfigError,
         "alpha (shape (3,)) and tau_s (shape (2,)) do not broadcast together"),
        ([0.0], {"alpha": np.zeros((2, 2))}, ConfigError,
         "alpha and tau_s must be scalars or 1-D arrays, got shape (2, 2)"),
        ([0.0], {"bound_m": -1.0}, ConfigError, "bound_m = -1.0 is out of range (0, inf) m"),
        ([0.0], {"sample_time_s": -0.02}, ConfigError, "sample_time_s = -0.02 is out of range (0, inf) s"),
        ([0.0], {"initial_offset_m": float("nan")}, ConfigError, "initial_offset_m = nan must be finite"),
    ],
)
def test_trajectory_whole_messages(
    leader: object, kwargs: dict[str, object], error: type[Exception], message: str
) -> None:
    args = {"alpha": 0.5, "tau_s": 0.5, **kwargs}
    assert _message(lambda: lateral_reference_trajectory(leader, **args), error) == message  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"return_accel_mps2": 0.0}, "return_accel_mps2 = 0.0 is out of range (0, inf) m/s^2 (or None)"),
        ({"initial_offset_m": float("inf")}, "initial_offset_m = inf must be finite"),
    ],
)
def test_reference_whole_messages(kwargs: dict[str, object], message: str) -> None:
    args = {"alpha": 0.5, "tau_s": 0.5, **kwargs}
    assert _message(lambda: LateralReference(**args), ConfigError) == message  # type: ignore[arg-type]


@pytest.mark.parametrize("settled", [True, False])
@pytest.mark.parametrize("value", [float("inf"), float("-inf")])
def test_update_rejects_infinite_offset_settled_or_not(settled: bool, value: float) -> None:
    ref = LateralReference(0.5, 0.5)
    message = _message(lambda: ref.update(value, leader_settled=settled), DataFormatError)
    assert message == f"leader_offset_m = {value} must be finite (NaN: no leader)"


def test_defaults_are_the_papers_values() -> None:
    ref = LateralReference(0.5, 0.5)
    assert (ref.bound_m[0], ref.return_speed_mps, ref.return_accel_mps2) == (0.625, 0.3, 0.5)
    assert ref.bound_m[0] == pytest.approx(safe_lateral_bound_m(3.75, 2.1))
    explicit = LateralReference(0.5, 0.5, bound_m=0.625, return_speed_mps=0.3, return_accel_mps2=0.5)
    leader = np.concatenate([_leader_weave(100, amplitude_m=0.8), np.full(50, np.nan)])
    for y in leader:
        offset = None if np.isnan(y) else float(y)
        assert ref.update(offset)[0] == explicit.update(offset)[0]


@pytest.mark.parametrize("start_m", [0.5, -0.5])
@pytest.mark.parametrize(("accel_kwargs", "a_max"), [({}, 0.5), ({"return_accel_mps2": 1.5}, 1.5)])
def test_return_from_rest_starts_with_one_acceleration_step(
    start_m: float, accel_kwargs: dict[str, float], a_max: float
) -> None:
    # At rest, far from the centre: the lateral speed grows by a_max * Ts in the first sample.
    ref = LateralReference(1.0, 0.0, initial_offset_m=start_m, **accel_kwargs)
    assert ref.update(None)[0] == pytest.approx(start_m - np.sign(start_m) * a_max * TS**2, rel=0, abs=1e-15)
    assert ref.lateral_speed_mps[0] == pytest.approx(-np.sign(start_m) * a_max * TS)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_return_snaps_to_centre_just_below_threshold(sign: float) -> None:
    # At 1e-4 m the exponential approach still runs: y (1 - a_max Ts / (2 v_max)) from rest.
    at_threshold = LateralReference(1.0, 0.0, initial_offset_m=sign * 1e-4)
    assert at_threshold.update(None)[0] == pytest.approx(sign * 1e-4 * (1.0 - 0.5 * TS / 0.6))
    below = LateralReference(1.0, 0.0, initial_offset_m=sign * 0.99e-4)
    assert below.update(None)[0] == 0.0


def test_fast_return_stops_at_centre_without_crossing() -> None:
    ref = LateralReference(1.0, 0.0)
    for y in (0.0, 0.2, 0.01):  # the reference rushes towards the centre at 9.5 m/s
        ref.update(y)
    assert ref.update(None)[0] == pytest.approx(0.01 - (0.3 - 0.5 * TS) * TS)  # 0.29 m/s
    assert ref.update(None)[0] == 0.0  # 0.28 m/s would cross the centre-line: it stops there
    assert ref.update(None)[0] == 0.0


def test_initial_offset_outside_bound_is_clipped_but_remembered() -> None:
    ref = LateralReference(1.0, 0.0, bound_m=0.3, initial_offset_m=0.5)
    assert ref.offset_m[0] == 0.3
    leader = np.array([0.0, -0.4, -0.5])
    expected = lateral_reference_trajectory(leader, 1.0, 0.0, bound_m=0.3, initial_offset_m=0.5)
    np.testing.assert_allclose(expected, [0.3, 0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(_online(ref, leader), expected, atol=1e-12)
    ref.reset()
    np.testing.assert_allclose(_online(ref, leader), expected, atol=1e-12)


def test_tracking_flag_is_a_bool_array() -> None:
    ref = LateralReference(1.0, 0.0)
    assert ref.tracking.dtype == bool and ref.tracking.tolist() == [False]
    ref.update(0.1)
    assert ref.tracking.tolist() == [True]
    ref.update(0.1, leader_settled=False)
    assert ref.tracking.tolist() == [False]
    ref.update(0.1)
    ref.update(None)
    assert ref.tracking.tolist() == [False]


# --------------------------------------------------------------------------- many copies


def _samples(rng: np.random.Generator, n: int, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Leader offsets (NaN: no leader), settled flags and which copies sample, in runs."""
    offset = np.cumsum(rng.normal(0.0, 0.03, (steps, n)), axis=0)
    offset[np.repeat(rng.random((steps // 25 + 1, n)) < 0.2, 25, axis=0)[:steps]] = np.nan
    settled = np.repeat(rng.random((steps // 40 + 1, n)) < 0.8, 40, axis=0)[:steps]
    take = rng.random((steps, n)) < 0.9
    return offset, settled, take


@pytest.mark.parametrize(("seed", "sample_time_s", "return_accel_mps2"), [(0, 0.02, 0.5), (1, 0.1, None),
                                                                          (2, 0.05, 1.5)])
def test_each_copy_equals_a_batch_of_one_with_its_parameters_exactly(
    seed: int, sample_time_s: float, return_accel_mps2: float | None
) -> None:
    # Random per-copy parameters; rows reset and restart (new alpha, tau from the current
    # offset) at different times; a random mask of copies takes each sample.
    rng = np.random.default_rng(seed)
    n, steps = 7, 1200
    alpha, tau = rng.uniform(-1.0, 1.0, n), rng.uniform(0.0, 2.0, n)
    bound, start = rng.uniform(0.1, 0.8, n), rng.uniform(-1.0, 1.0, n)
    common = {"sample_time_s": sample_time_s, "return_accel_mps2": return_accel_mps2}
    batch = LateralReference(alpha, tau, bound_m=bound, initial_offset_m=start, **common)
    ones = [LateralReference(alpha[k], tau[k], bound_m=bound[k], initial_offset_m=start[k], **common)
            for k in range(n)]
    offset, settled, take = _samples(rng, n, steps)
    for t in range(steps):
        if t % 150 == 70:
            rows = np.flatnonzero(rng.random(n) < 0.4)
            batch.reset(rows)
            for k in rows:
                ones[k].reset()
        if t % 110 == 30:
            rows = rng.random(n) < 0.4  # a bool mask this time
            new_alpha, new_tau = rng.uniform(-1.0, 1.0, rows.sum()), rng.uniform(0.0, 2.0, rows.sum())
            current = batch.offset_m[rows]
            batch.restart(rows, new_alpha, new_tau, current)
            for j, k in enumerate(np.flatnonzero(rows)):
                ones[k].restart(None, new_alpha[j], new_tau[j], current[j])
        out = batch.update(offset[t], settled[t], rows=take[t])
        for k, one in enumerate(ones):
            if take[t, k]:
                one.update(offset[t, k], settled[t, k])
        for name in ("offset_m", "lateral_speed_mps", "tracking"):
            np.testing.assert_array_equal(getattr(batch, name), [getattr(one, name)[0] for one in ones])
        np.testing.assert_array_equal(out, batch.offset_m)
        assert np.all(np.abs(out) <= bound)


def test_restart_is_a_newly_constructed_reference() -> None:
    leader = _leader_weave(300, amplitude_m=0.8)
    ref = LateralReference(0.3, 0.1, bound_m=0.5)
    _online(ref, leader[:100])
    current = float(ref.offset_m[0])
    ref.restart(None, -0.9, 1.7, current)  # a longer delay than the buffer held
    fresh = LateralReference(-0.9, 1.7, bound_m=0.5, initial_offset_m=current)
    assert (ref.alpha[0], ref.tau_s[0], ref.delay_samples[0]) == (-0.9, 1.7, 85)
    np.testing.assert_array_equal(_online(ref, leader[100:]), _online(fresh, leader[100:]))
    np.testing.assert_allclose(_online(LateralReference(-0.9, 1.7, bound_m=0.5, initial_offset_m=current),
                                       leader[100:]),
                               lateral_reference_trajectory(leader[100:], -0.9, 1.7, bound_m=0.5,
                                                            initial_offset_m=current), atol=1e-12)


def test_online_equals_offline_for_every_copy_of_a_batch() -> None:
    leader = _leader_weave(500, amplitude_m=0.8)
    alphas, taus = np.array([1.0, 0.913, -0.6, 0.0]), np.array([0.5, 1.03, 0.0, 2.0])
    ref = LateralReference(alphas, taus, initial_offset_m=0.1)
    online = np.array([ref.update(np.full(4, y), True) for y in leader]).T
    offline = lateral_reference_trajectory(leader, alphas, taus, bound_m=0.625, initial_offset_m=0.1)
    np.testing.assert_allclose(online, offline, atol=1e-12)


def test_masked_rows_keep_their_state() -> None:
    ref = LateralReference([1.0, 1.0, 1.0], 0.0)
    ref.update(np.zeros(3), True)
    out = ref.update(np.full(3, 0.2), np.ones(3, dtype=bool), rows=[0, 2])
    np.testing.assert_allclose(out, [0.2, 0.0, 0.2])
    np.testing.assert_allclose(ref.lateral_speed_mps, [0.2 / TS, 0.0, 0.2 / TS])
    ref.update(np.full(3, 0.4), True, rows=np.array([False, True, False]))
    np.testing.assert_allclose(ref.offset_m, [0.2, 0.4, 0.2])
    ref.reset([])  # no rows: nothing changes
    np.testing.assert_allclose(ref.offset_m, [0.2, 0.4, 0.2])


def test_copies_count_from_the_arrays_or_from_n() -> None:
    assert LateralReference(0.5, 0.5).n == 1
    assert LateralReference([0.5, 0.2], 0.5).n == 2
    ref = LateralReference(0.5, [0.0, 0.5, 1.0], bound_m=0.3, n=3)
    np.testing.assert_array_equal(ref.delay_samples, [0, 25, 50])
    np.testing.assert_array_equal(ref.bound_m, [0.3, 0.3, 0.3])
    assert LateralReference(0.5, 0.5, n=4).offset_m.shape == (4,)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"alpha": [0.5, 0.2, 0.0, 1.5]}, "alpha[3] = 1.5 is out of range [-1, 1] (dimensionless)"),
        ({"tau_s": [0.5, np.nan]}, "tau_s[1] = nan must be finite"),
        ({"bound_m": [0.5, -0.1]}, "bound_m[1] = -0.1 is out of range (0, inf) m"),
        ({"initial_offset_m": [0.0, np.inf]}, "initial_offset_m[1] = inf must be finite"),
        ({"alpha": ["0.5"]}, "alpha[0] = '0.5' must be a real number"),
        ({"alpha": [0.5, 0.5], "tau_s": [0.5, 0.5, 0.5]},
         "alpha, tau_s, bound_m and initial_offset_m have different lengths [2, 3]; pass one value or n values each"),
        ({"alpha": [0.5, 0.5], "n": 3}, "alpha must be a scalar or an array of shape (3,), got shape (2,)"),
        ({"alpha": np.zeros((2, 2))}, "alpha must be a scalar or a 1-D array, got shape (2, 2)"),
        ({"n": 0}, "n = 0 is out of range [1, inf)"),
    ],
)
def test_per_copy_validation_names_the_element(kwargs: dict[str, object], message: str) -> None:
    args = {"alpha": 0.5, "tau_s": 0.5, **kwargs}
    assert _message(lambda: LateralReference(**args), ConfigError) == message  # type: ignore[arg-type]


def test_restart_and_update_refuse_bad_inputs() -> None:
    ref = LateralReference(0.5, 0.5, n=3)
    assert _message(lambda: ref.restart([0, 1], [0.5, 0.2], [0.1, 2.5], 0.0), ConfigError) == \
        "tau_s[1] = 2.5 is out of range [0, 2] s"
    assert _message(lambda: ref.restart([0, 1], [0.5, 0.2, 0.1], 0.1, 0.0), ConfigError) == \
        "alpha must be a scalar or an array of shape (2,), got shape (3,)"
    np.testing.assert_array_equal(ref.alpha, [0.5, 0.5, 0.5])  # a refused restart changes nothing
    assert _message(lambda: ref.update(0.1, True), DataFormatError) == \
        "leader_offset_m must have shape (3,) (NaN: no leader), got shape ()"
    assert _message(lambda: ref.update(np.zeros(3), np.ones(2, dtype=bool)), DataFormatError) == \
        "leader_settled must be a bool or have shape (3,), got shape (2,)"
    assert _message(lambda: ref.update(np.zeros(3), True, rows=np.ones(2, dtype=bool)), ConfigError) == \
        "rows: a bool mask must have shape (3,), got (2,)"
