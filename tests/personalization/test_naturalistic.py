"""Car-following extraction, cross-correlation lag and the recording analysis, against known truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from experiments.data.synthetic_highd import synthesise_recording
from hwp_env.errors import ConfigError, DataFormatError
from personalization.highd import load_recording
from personalization.naturalistic import (
    PAIR_COLUMNS,
    FollowingRule,
    NaturalisticConfig,
    analyse_recording,
    clearest_pair,
    extract_following_pairs,
    response_lag,
)
from tests.personalization.test_highd import write_small_recording


def _smooth_signal(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    kernel = np.hanning(51)
    return np.convolve(rng.standard_normal(n + 200), kernel / kernel.sum(), mode="same")[100:-100]


@pytest.mark.parametrize("lag_s", [0.96, 0.4, -0.52])
def test_response_lag_recovers_a_known_delay_between_samples(lag_s: float) -> None:
    ts = 0.04
    fine = _smooth_signal(40 * 500)  # 1 ms grid
    shift = int(round(lag_s * 1000))
    base = np.arange(1000, 1000 + 40 * 400, 40)
    leader, follower = fine[base], 0.6 * fine[base - shift] + 0.1
    estimate = response_lag(leader, follower, ts, max_lag_s=2.0)
    assert estimate.lag_s == pytest.approx(lag_s, abs=0.01)
    assert estimate.correlation > 0.9  # below 1: the normalisation uses the full series


def test_response_lag_of_a_constant_series_is_nan_and_errors_are_clear() -> None:
    leader = np.sin(np.arange(500) / 20.0)
    assert np.isnan(response_lag(leader, np.zeros(500), 0.04).lag_s)
    with pytest.raises(DataFormatError, match="equal length"):
        response_lag(leader, leader[:-1], 0.04)
    with pytest.raises(DataFormatError, match="needs at least 225 samples, got 100"):
        response_lag(leader[:100], leader[:100], 0.04)
    with pytest.raises(DataFormatError, match="NaN or inf"):
        response_lag(np.r_[leader[:-1], np.nan], leader, 0.04)
    with pytest.raises(ConfigError, match=r"response_lag.max_lag_s = 0 is out of range \(0, inf\) s"):
        response_lag(leader, leader, 0.04, max_lag_s=0)


def test_pairs_are_the_same_lane_stretches_of_follower_and_preceding_vehicle(tmp_path: Path) -> None:
    write_small_recording(tmp_path)
    pairs = extract_following_pairs(load_recording(tmp_path, "01"))
    assert [(p.follower_id, p.leader_id, p.lane_id, p.driving_direction) for p in pairs] == [
        (2, 1, 8, 2), (4, 3, 2, 1)]
    assert pairs[0].n_samples == 400 and pairs[0].duration_s == pytest.approx(16.0)
    assert np.allclose(pairs[0].follower_offset_m, 0.3, atol=0.006)
    assert np.allclose(pairs[1].follower_offset_m, 0.3, atol=0.006)
    assert pairs[0].time_s[-1] == pytest.approx(15.96)


def test_lane_changes_cut_pairs_with_a_margin(tmp_path: Path) -> None:
    # The lower follower leaves lane 8 at frame 201: 200 frames (8 s) of following remain,
    # minus the 3 s margin: too short for 10 s, long enough for 4 s.
    write_small_recording(tmp_path, lane_change=True)
    rec = load_recording(tmp_path, "01")
    assert [p.follower_id for p in extract_following_pairs(rec)] == [4]
    short = extract_following_pairs(rec, FollowingRule(min_duration_s=4.0, lane_change_margin_s=3.0))
    lower = [p for p in short if p.follower_id == 2]
    assert len(lower) == 1 and lower[0].n_samples == 200 - 75
    no_margin = extract_following_pairs(rec, FollowingRule(min_duration_s=4.0, lane_change_margin_s=0.0))
    assert [p.n_samples for p in no_margin if p.follower_id == 2] == [200]


def test_preceding_id_of_an_absent_vehicle_is_an_error(tmp_path: Path) -> None:
    paths = write_small_recording(tmp_path)
    tracks = pd.read_csv(paths["tracks"])
    tracks.loc[(tracks["id"] == 2) & (tracks["frame"] == 11), "precedingId"] = 7  # no vehicle 7
    tracks.to_csv(paths["tracks"], index=False, float_format="%.2f")
    with pytest.raises(DataFormatError, match="vehicle 2 has precedingId 7 at frame 11"):
        extract_following_pairs(load_recording(tmp_path, "01"))


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ConfigError, match=r"FollowingRule.min_duration_s = 0 is out of range \(0, inf\) s"):
        FollowingRule(min_duration_s=0)
    with pytest.raises(ConfigError, match=r"max_lag_s = 5.0 s needs pairs of at least 15.0 s"):
        NaturalisticConfig(max_lag_s=5.0)
    with pytest.raises(ConfigError, match="must be a FollowingRule"):
        NaturalisticConfig(rule=10.0)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory):
    directory = tmp_path_factory.mktemp("synthetic")
    truth = synthesise_recording(directory, "01", n_vehicles=240, seed=3)
    result = analyse_recording(load_recording(directory, "01"))
    table = result.table.merge(truth.followers.rename(columns={"affected": "truth"}),
                               left_on="follower_id", right_on="id")
    return truth, result, table


def test_synthetic_recording_pairs_are_the_true_leaders(synthetic) -> None:
    truth, result, table = synthetic
    assert list(result.table.columns) == list(PAIR_COLUMNS)
    assert (table["leader_id_x"] == table["leader_id_y"]).all()
    assert result.summary["n_pairs"] > 100 and (table["duration_s"] >= 10.0).all()


def test_synthetic_recording_recovers_the_affected_followers_and_their_parameters(synthetic) -> None:
    _, result, table = synthetic
    hit = table[table["truth"]]
    miss = table[~table["truth"]]
    # The affected test on naturalistic-like wander: most responders found, few false alarms.
    assert hit["affected"].mean() > 0.85
    assert miss["affected"].mean() < 0.3
    found = hit[hit["affected"]]
    assert (found["lag_s"] - found["tau_s"]).abs().median() < 0.05
    assert (found["tau_s_pooled"] - found["tau_s"]).abs().median() < 0.05
    assert (found["alpha_pooled"] - found["alpha"]).abs().median() < 0.25
    share = result.summary["affected_share"]
    assert share == pytest.approx(table["affected"].mean())
    assert result.summary["lag_s"]["n"] == int(table["affected"].sum())
    best = clearest_pair(result.table)
    assert best is not None and result.table.loc[best, "affected"]
    assert result.table.loc[best, "lag_correlation"] == result.table.loc[
        result.table["affected"] & result.table["stimulus"], "lag_correlation"].max()
