"""The shared T_p rule on synthetic data with a known headway."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from hwp_env.errors import ConfigError, DataFormatError
from personalization.headway import (
    SteadyFollowingRule,
    assign_speed_bands,
    fill_missing_bands,
    personal_time_headway,
    steady_following_mask,
    time_headway_per_band,
)

DT = 0.1


def _stages(headways: dict[int, float], seconds: float = 60.0):
    """Steady following at each stage speed with a known headway, joined by ramps."""
    t, gap, v, v_lead, label = [], [], [], [], []
    now = 0.0
    for band, headway in headways.items():
        n = int(seconds / DT)
        speed = band / 3.6 + 0.05 * np.sin(np.arange(n) * DT)  # small steady wobble
        t.append(now + np.arange(n) * DT)
        v.append(speed)
        v_lead.append(speed)
        gap.append(headway * speed)
        label.append(np.full(n, float(band)))
        now += n * DT
    return (np.concatenate(x) for x in (t, gap, v, v_lead, label))


def test_known_headway_per_band_from_speed_and_from_labels() -> None:
    truth = {90: 1.8, 100: 2.1, 110: 2.4, 120: 2.9}
    t, gap, v, v_lead, label = _stages(truth)
    by_speed = personal_time_headway(t, gap, v, v_lead)
    by_label = personal_time_headway(t, gap, v, v_lead, band_labels=label)
    for result in (by_speed, by_label):
        assert set(result.time_headway_s) == set(truth)
        for band, headway in truth.items():
            assert result.time_headway_s[band] == pytest.approx(headway, rel=1e-9)


def test_transients_are_excluded() -> None:
    n = 600
    t = np.arange(n) * DT
    v = np.full(n, 25.0)
    v_lead = v.copy()
    gap = 1.5 * v
    # A cut-in at 20 s: leader 10 m closer and 3 m/s slower for 5 s.
    cut = (t >= 20) & (t < 25)
    gap[cut] = 1.5 * 25.0 - 10.0
    v_lead[cut] = 22.0
    mask = steady_following_mask(t, gap, v, v_lead)
    assert not mask[cut].any()
    assert not mask[t < 3.0].any()  # settle time after the leader appears
    assert mask[(t > 30)].all()
    est = time_headway_per_band(gap, v, np.full(n, 90.0), mask)
    assert est.time_headway_s[90] == pytest.approx(1.5)


def test_leader_absence_restarts_settle_time_and_exclusions_have_margins() -> None:
    n = 400
    t = np.arange(n) * DT
    v = np.full(n, 30.0)
    gap = 2.0 * v
    gap[100:120] = np.nan  # no leader from 10 s to 12 s
    exclude = np.zeros(n, bool)
    exclude[300] = True  # a merge at 30 s
    rule = SteadyFollowingRule(settle_time_s=3.0, exclusion_margin_s=2.0)
    mask = steady_following_mask(t, gap, v, v, exclude=exclude, rule=rule)
    assert not mask[120:150].any() and mask[151:270].all()
    # The excluded 28..32 s break the stretch: following restarts, settled from 35.1 s.
    assert not mask[280:351].any() and mask[352:].all()


def test_slow_and_accelerating_samples_are_dropped() -> None:
    t = np.arange(100) * DT
    v = np.linspace(2.0, 30.0, 100)  # 2.8 m/s^2
    mask = steady_following_mask(t, 1.5 * v, v, v, rule=SteadyFollowingRule(settle_time_s=0))
    assert not mask.any()


def test_bands_nearest_centre_within_half_width() -> None:
    speeds = np.array([90.0, 94.9, 95.1, 84.0, 126.0]) / 3.6
    bands = assign_speed_bands(speed_mps=speeds)
    np.testing.assert_array_equal(bands[:3], [90.0, 90.0, 100.0])
    assert np.isnan(bands[3:]).all()
    with pytest.raises(DataFormatError, match="not one of bands_kmh"):
        assign_speed_bands(band_labels=[95.0])
    with pytest.raises(ConfigError, match="exactly one"):
        assign_speed_bands()


def test_sparse_band_is_left_out_and_fill_holds_nearest() -> None:
    est = time_headway_per_band(
        np.full(15, 50.0), np.full(15, 25.0), np.r_[np.full(12, 90.0), np.full(3, 100.0)],
        np.ones(15, bool),
    )
    assert est.time_headway_s == {90: 2.0} and est.n_samples == {90: 12, 100: 3}
    assert fill_missing_bands({100: 2.0, 120: 3.0}) == {90: 2.0, 100: 2.0, 110: 2.0, 120: 3.0}
    with pytest.raises(DataFormatError, match="no band"):
        fill_missing_bands({})


def test_rule_validates_fields() -> None:
    with pytest.raises(ConfigError, match=r"SteadyFollowingRule.max_relative_speed_mps = -1.0 is out of range \[0, inf\) m/s"):
        SteadyFollowingRule(max_relative_speed_mps=-1.0)


def _steady(n: int = 200, speed: float = 25.0, headway: float = 1.5):
    t = np.arange(n) * DT
    v = np.full(n, speed)
    return t, headway * v, v, v.copy()


@pytest.mark.parametrize(
    ("field", "value", "change"),
    [
        # Each case trips exactly one filter of the rule, on the second half of the samples.
        ("min_follower_speed_mps", 5.0, "slow"),
        ("max_time_headway_s", 6.0, "far"),
        ("max_relative_speed_mps", None, "closing"),
        ("max_abs_accel_mps2", None, "accelerating"),
    ],
)
def test_each_filter_alone_drops_exactly_its_samples(field, value, change) -> None:
    t, gap, v, v_lead = _steady()
    half = slice(100, None)
    accel = np.zeros_like(t)
    rule = SteadyFollowingRule(settle_time_s=0.0)
    if change == "slow":  # 4.9 m/s at 1.5 s headway: only the speed filter objects
        v[half], v_lead[half], gap[half] = 4.9, 4.9, 1.5 * 4.9
    elif change == "far":  # 6.1 s headway (gap / v, not gap / (v * 3.6) = 1.7 s)
        gap[half] = 6.1 * 25.0
    elif change == "closing":
        v_lead[half] = 25.0 - rule.max_relative_speed_mps - 0.1
    else:
        accel[half] = rule.max_abs_accel_mps2 + 0.1
    mask = steady_following_mask(t, gap, v, v_lead, follower_accel_mps2=accel, rule=rule)
    assert mask[:100].all() and not mask[half].any()
    # Loosening that one filter keeps the samples again: no other filter was involved.
    if value is not None:
        loose = SteadyFollowingRule(settle_time_s=0.0, **{field: 4.0 if change == "slow" else 7.0})
        loose_mask = steady_following_mask(t, gap, v, v_lead, follower_accel_mps2=accel, rule=loose)
        assert loose_mask.all()


def test_headway_just_inside_the_limit_is_kept() -> None:
    t, gap, v, v_lead = _steady(headway=5.9)
    rule = SteadyFollowingRule(settle_time_s=0.0)
    assert steady_following_mask(t, gap, v, v_lead, follower_accel_mps2=np.zeros_like(t), rule=rule).all()


@pytest.mark.parametrize(
    ("field", "bad", "message"),
    [
        ("settle_time_s", -0.1, r"SteadyFollowingRule.settle_time_s = -0.1 is out of range \[0, inf\) s"),
        ("exclusion_margin_s", -1.0, r"SteadyFollowingRule.exclusion_margin_s = -1.0 is out of range \[0, inf\) s"),
        ("min_follower_speed_mps", -2.0, r"SteadyFollowingRule.min_follower_speed_mps = -2.0 is out of range \[0, inf\) m/s"),
        ("max_abs_accel_mps2", -0.5, r"SteadyFollowingRule.max_abs_accel_mps2 = -0.5 is out of range \[0, inf\) m/s\^2"),
        ("max_time_headway_s", 0.0, r"SteadyFollowingRule.max_time_headway_s = 0.0 is out of range \(0, inf\) s"),
        ("min_samples", 0, r"SteadyFollowingRule.min_samples = 0 is out of range \[1, inf\)"),
        ("min_samples", 2.5, r"SteadyFollowingRule.min_samples = 2.5 must be an integer$"),
    ],
)
def test_each_rule_field_is_checked_with_its_name_range_and_unit(field, bad, message) -> None:
    with pytest.raises(ConfigError, match=f"^{message}"):
        SteadyFollowingRule(**{field: bad})
    SteadyFollowingRule(**{field: 0.0 if field != "max_time_headway_s" and field != "min_samples" else 1})


def test_mask_input_errors_name_the_argument() -> None:
    t, gap, v, v_lead = _steady(n=5)
    with pytest.raises(DataFormatError, match=r"^time_s must be strictly increasing$"):
        steady_following_mask(np.r_[0.0, 0.1, 0.1, 0.2, 0.3], gap, v, v_lead)
    with pytest.raises(DataFormatError, match=r"^time_s must be one-dimensional, got shape \(1, 5\)$"):
        steady_following_mask(t[None, :], gap, v, v_lead)
    with pytest.raises(DataFormatError, match=r"^gap_m has 4 samples, expected 5$"):
        steady_following_mask(t, gap[:4], v, v_lead)
    with pytest.raises(DataFormatError, match=r"^follower_speed_mps has 4 samples, expected 5$"):
        steady_following_mask(t, gap, v[:4], v_lead)
    with pytest.raises(DataFormatError, match=r"^leader_speed_mps has 6 samples, expected 5$"):
        steady_following_mask(t, gap, v, np.r_[v_lead, 1.0])
    with pytest.raises(DataFormatError, match=r"^follower_accel_mps2 has 4 samples, expected 5$"):
        steady_following_mask(t, gap, v, v_lead, follower_accel_mps2=np.zeros(4))
    for name in ("leader_present", "same_lane", "exclude"):
        with pytest.raises(DataFormatError, match=rf"^{name} has shape \(4,\), expected \(5,\)$"):
            steady_following_mask(t, gap, v, v_lead, **{name: np.ones(4, bool)})
    # One sample is a valid input (no order to check), and so are two equal-speed samples.
    assert steady_following_mask(t[:1], gap[:1], v[:1], v_lead[:1]).shape == (1,)


def test_two_samples_are_checked_for_order_and_differentiated() -> None:
    t = np.r_[0.0, DT]
    rule = SteadyFollowingRule(settle_time_s=0.0)
    with pytest.raises(DataFormatError, match=r"^time_s must be strictly increasing$"):
        steady_following_mask(np.r_[0.0, 0.0], np.r_[30.0, 30.0], np.r_[25.0, 25.0], np.r_[25.0, 25.0])
    # Equal speeds: no acceleration, both kept; 25 -> 26 m/s in 0.1 s is 10 m/s^2, both dropped.
    assert steady_following_mask(t, np.r_[30.0, 30.0], np.r_[25.0, 25.0], np.r_[25.0, 25.0], rule=rule).all()
    v = np.r_[25.0, 26.0]
    assert not steady_following_mask(t, 1.5 * v, v, v, rule=rule).any()


def test_no_leader_at_all_selects_nothing() -> None:
    t, gap, v, v_lead = _steady(n=50)
    mask = steady_following_mask(t, np.full_like(gap, np.nan), v, v_lead)
    assert mask.shape == (50,) and mask.dtype == bool and not mask.any()


@pytest.mark.parametrize("margin", [0.0, 0.5, 2.0])
def test_every_excluded_sample_drops_its_margin_on_both_sides(margin) -> None:
    # Three isolated exclusions; with no settle time the mask is exactly "farther than the
    # margin from every excluded sample" (a sample exactly at the margin is dropped).
    n, marks = 400, (50, 120, 300)
    t, gap, v, v_lead = _steady(n=n)
    exclude = np.zeros(n, bool)
    exclude[list(marks)] = True
    rule = SteadyFollowingRule(settle_time_s=0.0, exclusion_margin_s=margin)
    mask = steady_following_mask(t, gap, v, v_lead, exclude=exclude, rule=rule)
    k = round(margin / DT)
    expected = np.ones(n, bool)
    for m in marks:
        expected[m - k : m + k + 1] = False
    np.testing.assert_array_equal(mask, expected)


@pytest.mark.parametrize("name", ["leader_present", "same_lane", "exclude"])
def test_caller_masks_given_as_0_1_integers_act_as_booleans(name) -> None:
    # A log column of 0/1 flags: leader absent / other lane at 10..12 s, or a merge at 10 s.
    t, gap, v, v_lead = _steady(n=300)
    flags = np.zeros(300, int) if name == "exclude" else np.ones(300, int)
    if name == "exclude":
        flags[100] = 1
        dropped = slice(80, 121)  # the 2 s margin
    else:
        flags[100:120] = 0
        dropped = slice(100, 120)
    rule = SteadyFollowingRule(settle_time_s=0.0)
    mask = steady_following_mask(t, gap, v, v_lead, rule=rule, **{name: flags})
    expected = np.ones(300, bool)
    expected[dropped] = False
    assert mask.dtype == bool
    np.testing.assert_array_equal(mask, expected)


@pytest.mark.parametrize(
    ("quantity", "kept", "dropped"),
    [
        # Every limit of the rule is inclusive: the value on the limit is kept.
        ("speed", 5.0, 4.999),
        ("leader_speed", 26.0, 26.001),  # follower at 25 m/s: |relative speed| 1 m/s
        ("leader_speed", 24.0, 23.999),
        ("accel", 0.5, 0.501),
        ("accel", -0.5, -0.501),
        ("gap", 150.0, 150.01),  # 6 s at 25 m/s
        ("gap", 0.0, -0.01),
        ("gap", 0.5, -0.5),
    ],
)
def test_each_limit_keeps_its_boundary_value(quantity, kept, dropped) -> None:
    rule = SteadyFollowingRule(settle_time_s=0.0)
    for value, keep in ((kept, True), (dropped, False)):
        t, gap, v, v_lead = _steady(n=20)
        accel = np.zeros_like(t)
        if quantity == "speed":
            v[:], v_lead[:], gap[:] = value, value, 1.5 * value
        elif quantity == "leader_speed":
            v_lead[:] = value
        elif quantity == "accel":
            accel[:] = value
        else:
            gap[:] = value
        mask = steady_following_mask(t, gap, v, v_lead, follower_accel_mps2=accel, rule=rule)
        assert mask.all() if keep else not mask.any(), (quantity, value)


def test_standstill_is_dropped_silently_and_a_crawl_is_measured() -> None:
    # With no minimum speed, a crawl at 0.5 m/s and a 1 s headway is steady following; a
    # stopped follower has an infinite headway (and no RuntimeWarning for gap / 0).
    t = np.arange(4) * DT
    v = np.r_[0.0, 0.0, 0.5, 0.5]
    gap = np.r_[3.0, 0.0, 0.5, 0.5]
    rule = SteadyFollowingRule(settle_time_s=0.0, min_follower_speed_mps=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mask = steady_following_mask(t, gap, v, v, follower_accel_mps2=np.zeros(4), rule=rule)
    np.testing.assert_array_equal(mask, [False, False, True, True])


def test_integer_band_labels_come_back_as_floats() -> None:
    bands = assign_speed_bands(band_labels=[90, 100])
    assert bands.dtype == np.float64
    np.testing.assert_array_equal(bands, [90.0, 100.0])


def test_band_limits_and_a_single_band() -> None:
    # 10 m/s is exactly 36 km/h: 6 km/h from the 30 band, on the half width, is inside.
    np.testing.assert_array_equal(assign_speed_bands(speed_mps=[10.0], bands_kmh=(30, 50), half_width_kmh=6.0), [30.0])
    assert np.isnan(assign_speed_bands(speed_mps=[10.0], bands_kmh=(30, 50), half_width_kmh=5.9)).all()
    np.testing.assert_array_equal(assign_speed_bands(speed_mps=[25.0], bands_kmh=(90,)), [90.0])
    np.testing.assert_array_equal(assign_speed_bands(band_labels=[90.0, np.nan], bands_kmh=(90,)), [90.0, np.nan])
    np.testing.assert_array_equal(assign_speed_bands(speed_mps=[25.1], half_width_kmh=0.5), [90.0])


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"speed_mps": [25.0], "bands_kmh": ()}, ValueError, r"bands_kmh is empty; give at least one band centre in km/h"),
        ({"band_labels": [90.0], "bands_kmh": []}, ValueError, r"bands_kmh is empty; give at least one band centre in km/h"),
        ({}, ValueError, r"give exactly one of speed_mps or band_labels"),
        ({"speed_mps": [25.0], "band_labels": [90.0]}, ValueError, r"give exactly one of speed_mps or band_labels"),
        ({"band_labels": [90.0, np.nan, 95.0]}, ValueError, r"band label 95.0 is not one of bands_kmh \(90, 100, 110, 120\)"),
        ({"band_labels": [[90.0, 100.0]]}, ValueError, r"band_labels must be one-dimensional, got shape \(1, 2\)"),
        ({"speed_mps": [[25.0, 30.0]]}, ValueError, r"speed_mps must be one-dimensional, got shape \(1, 2\)"),
        ({"speed_mps": [25.0], "half_width_kmh": 0.0}, ConfigError, r"half_width_kmh = 0.0 is out of range \(0, inf\) km/h"),
        ({"speed_mps": [25.0], "half_width_kmh": -5.0}, ConfigError, r"half_width_kmh = -5.0 is out of range \(0, inf\) km/h"),
    ],
)
def test_band_input_errors_say_what_to_give(kwargs, error, message) -> None:
    with pytest.raises(error, match=f"^{message}$"):
        assign_speed_bands(**kwargs)


@pytest.mark.parametrize(
    ("gap", "v", "bands", "mask", "message"),
    [
        ([[1.0, 2.0, 3.0]], [1.0, 2.0, 3.0], [90.0] * 3, [True] * 3, r"gap_m must be one-dimensional, got shape \(1, 3\)"),
        ([1.0, 2.0, 3.0], [1.0, 2.0], [90.0] * 3, [True] * 3, r"follower_speed_mps has 2 samples, expected 3"),
        ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [90.0] * 4, [True] * 3, r"bands has 4 samples, expected 3"),
        ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [[90.0] * 3], [True] * 3, r"bands must be one-dimensional, got shape \(1, 3\)"),
        ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [90.0] * 3, [True] * 2, r"mask has shape \(2,\), expected \(3,\)"),
    ],
)
def test_per_band_input_errors_name_the_argument(gap, v, bands, mask, message) -> None:
    with pytest.raises(DataFormatError, match=f"^{message}$"):
        time_headway_per_band(gap, v, bands, mask)


def test_per_band_mean_counts_moving_samples_and_needs_min_samples() -> None:
    # Ten moving samples with headways 1.0, 1.11, ..., 2.0 s (mean 1.5 s; a 0.5 m/s crawl
    # among them); a stopped one is not a headway sample even if the caller's mask selects it.
    v = np.r_[np.full(9, 25.0), 0.5, 0.0]
    gap = np.r_[np.linspace(1.0, 2.0, 10) * v[:10], 3.0]
    bands = np.full(11, 90.0)
    est = time_headway_per_band(gap, v, bands, np.ones(11, bool))
    assert est.time_headway_s == {90: pytest.approx(1.5)} and est.n_samples == {90: 10}
    # The mask as 0/1 integers selects like booleans (not as indices): the first sample off
    # leaves nine, too few for the default ten, enough for nine (mean (15 - 1) / 9 s).
    assert time_headway_per_band(gap, v, bands, np.ones(11, int)).time_headway_s == {90: pytest.approx(1.5)}
    mask = np.r_[0, np.ones(10, int)]
    est = time_headway_per_band(gap, v, bands, mask)
    assert est.time_headway_s == {} and est.n_samples == {90: 9}
    assert time_headway_per_band(gap, v, bands, mask, min_samples=9).time_headway_s == {90: pytest.approx(14 / 9)}


@pytest.mark.parametrize(
    ("speed_kmh", "kwargs", "expected"),
    [
        (90.0, {}, {90: 1.5}),
        (84.5, {}, {}),  # 5.5 km/h from the 90 band: outside the default half width
        (84.5, {"half_width_kmh": 6.0}, {90: 1.5}),
        (90.0, {"rule": SteadyFollowingRule(max_time_headway_s=1.0)}, {}),
        (90.0, {"rule": SteadyFollowingRule(min_samples=1000)}, {}),  # 570 settled samples
        (90.0, {"same_lane": np.zeros(600, bool)}, {}),
        (80.0, {"bands_kmh": (80,)}, {80: 1.5}),
        (80.0, {"bands_kmh": (80,), "band_labels": np.full(600, 80.0)}, {80: 1.5}),
    ],
)
def test_personal_time_headway_passes_its_options_on(speed_kmh, kwargs, expected) -> None:
    t, gap, v, v_lead = _steady(n=600, speed=speed_kmh / 3.6)
    result = personal_time_headway(t, gap, v, v_lead, **kwargs)
    assert result.time_headway_s == pytest.approx(expected)


def test_fill_without_any_measured_band_says_so() -> None:
    with pytest.raises(DataFormatError, match=r"^no band has a measured time headway; nothing to fill from$"):
        fill_missing_bands({})
