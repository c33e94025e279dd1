"""Round trip: simulate drivers with known alpha and tau, ``hwp export-highd``, ``hwp highd``, recover them."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

import hwp_env  # noqa: F401  (registers the envs)
from controllers import HighwayPilot, comparison_algorithms, table2_profiles
from experiments import cli
from experiments.data.export_highd import TrafficRecorder, export_highd, load_traffic, traffic_path
from hwp_env.errors import ConfigError, LogFormatError
from hwp_env.logs import load_episode
from hwp_env.recording import EpisodeRecorder
from personalization.highd import load_recording

#: Two following stages with a short settling time: 2 car-following pairs per driver.
SCENARIO = {"stage_speeds_kmh": (100.0, 110.0), "settle_s": 10.0, "traffic_density_veh_per_km": 8.0}
#: Table 2 drivers: 1 (alpha 0.913, tau 1.03 s), 3 (0.367, 0.628 s), 0 (unaffected).
DRIVERS = ("1", "3", "0")


class SteeringNoise(gym.ActionWrapper):
    """Adds an Ornstein-Uhlenbeck process to the normalised steering action (realism)."""

    def __init__(self, env: gym.Env, sd: float = 0.02, correlation_s: float = 1.0, seed: int = 0) -> None:
        super().__init__(env)
        self._a = float(np.exp(-env.unwrapped.scenario_config.policy_dt_s / correlation_s))
        self._sd = sd
        self._rng = np.random.default_rng(seed)
        self._state = 0.0

    def action(self, action: np.ndarray) -> np.ndarray:
        self._state = self._a * self._state + self._sd * np.sqrt(1 - self._a ** 2) * self._rng.standard_normal()
        out = np.array(action, dtype=np.float32)
        out[1] = np.clip(out[1] + self._state, -1.0, 1.0)
        return out


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("highd-round-trip")
    profiles = {p.driver_id: p for p in table2_profiles()}
    for k, driver in enumerate(DRIVERS):
        base = gym.make("hwp/FollowingDriving-v0", config=SCENARIO)
        env = TrafficRecorder(EpisodeRecorder(SteeringNoise(base, seed=k), root / "logs" / f"driver-{driver}",
                                              extra_metadata={"driver_id": driver}))
        pilot = HighwayPilot.from_spec(comparison_algorithms(profiles[driver])["P"],
                                       env.unwrapped.scenario_config)
        obs, _ = env.reset(seed=10 + k)
        done, start = False, True
        while not done:
            action, _ = pilot.predict(obs, episode_start=start)
            start = False
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
        env.close()
    assert cli.main(["export-highd", str(root / "logs"), "--out", str(root / "highd"),
                     "--require-traffic"]) == 0
    # The simulated drivers are unbiased and the scripted leader makes one large excursion
    # per case: the raw-offset test (the paper's) is the meaningful one here.
    assert cli.main(["highd", str(root / "highd"), "--recording", "01", "--out", str(root / "out"),
                     "--align", "none"]) == 0
    source = pd.read_csv(root / "highd" / "01_hwpSource.csv", dtype={"driver_id": str})
    pairs = pd.read_csv(root / "out" / "pairs.csv")
    table = pairs.merge(source, left_on="follower_id", right_on="id")
    return root, profiles, source, table


def test_export_is_a_highd_recording_with_the_logged_offsets(round_trip) -> None:
    root, _, source, _ = round_trip
    rec = load_recording(root / "highd", "01")
    assert rec.frame_rate_hz == 25.0 and rec.n_off_lane_rows == 0
    assert set(source["role"]) == {"ego", "leader", "traffic"}
    assert (source["role"] == "leader").sum() == 2 * len(DRIVERS)  # one per stage
    tracks = rec.tracks
    for _, ego in source[source["role"] == "ego"].iterrows():
        log = load_episode(root / "logs" / ego["episode_file"]).data
        even = log[log["step"] % 2 == 0]
        rows = tracks[tracks["id"] == ego["id"]]
        assert len(rows) == len(even)
        # + left in the log and in the highD loader, to the CSV's 2 decimals.
        assert np.abs(rows["lateral_offset_m"].to_numpy() - even["ego_lateral_offset_m"].to_numpy()).max() < 0.011
        assert np.abs(rows["x_center_m"].to_numpy() - even["ego_x_m"].to_numpy()).max() < 0.011
        leaders = source[(source["role"] == "leader") & (source["episode_file"] == ego["episode_file"])]
        lead = tracks[tracks["id"].isin(leaders["id"])].sort_values("frame")
        logged = even[even["leader_present"]]
        assert len(lead) == len(logged)
        settled = logged["leader_settled"].to_numpy()
        assert np.abs(lead["lateral_offset_m"].to_numpy()[settled]
                      - logged["leader_lateral_offset_m"].to_numpy()[settled]).max() < 0.011
        traffic = load_traffic(traffic_path(root / "logs" / ego["episode_file"])).data
        n_traffic = (source["role"] == "traffic") & (source["episode_file"] == ego["episode_file"])
        # Vehicles that wrapped around the periodic window are new highD vehicles (those
        # seen in at least 2 frames of 25 Hz).
        seen = traffic[traffic["step"] % 2 == 0]["vehicle_id"].value_counts()
        assert n_traffic.sum() == (seen >= 2).sum() > env_traffic_count()


def env_traffic_count() -> int:
    env = gym.make("hwp/FollowingDriving-v0", config=SCENARIO)
    env.reset(seed=0)
    return env.unwrapped._traffic.count


def test_round_trip_recovers_the_affected_followers_lags_and_parameters(round_trip) -> None:
    root, profiles, _, table = round_trip
    ego = table[table["role"] == "ego"]
    assert sorted(ego["driver_id"]) == sorted(DRIVERS * 2)  # both stages of every driver
    for _, row in ego.iterrows():
        truth = profiles[row["driver_id"]]
        assert bool(row["affected"]) == (truth.style == "affected"), row["driver_id"]
        if truth.style == "affected":
            assert row["lag_s"] == pytest.approx(truth.tau_s, abs=0.1)
            assert row["tau_s_pooled"] == pytest.approx(truth.tau_s, abs=0.1)
            assert row["alpha_pooled"] == pytest.approx(truth.alpha, abs=0.05)
            assert row["alpha_paper"] == pytest.approx(truth.alpha, abs=0.06)
    traffic = table[table["role"] == "traffic"]
    assert len(traffic) > 0 and not traffic["affected"].any()  # they never move laterally
    summary = json.loads((root / "out" / "summary.json").read_text())
    assert summary["n_pairs"] == len(table) and summary["n_affected"] == 4
    assert summary["affected_share"] == pytest.approx(4 / len(table))
    assert summary["affected_share_with_stimulus"] == pytest.approx(4 / 6)
    assert summary["settings"]["affected_test"]["align"] == "none"


def test_highd_command_writes_report_and_figures(round_trip) -> None:
    root = round_trip[0]
    out = root / "out"
    for name in ("pairs.csv", "summary.json", "report.md", "fig1_clearest_pair.png", "distributions.png"):
        assert (out / name).stat().st_size > 0, name
    report = (out / "report.md").read_text()
    assert "| affected pairs | 4 (" in report and "![clearest pair](fig1_clearest_pair.png)" in report


def test_command_errors_are_one_line_with_status_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["highd", str(tmp_path / "nothing"), "--out", str(tmp_path / "out")]) == 2
    assert "does not exist; pass the folder holding NN_tracks.csv" in capsys.readouterr().err
    (tmp_path / "logs").mkdir()
    assert cli.main(["export-highd", str(tmp_path / "logs"), "--out", str(tmp_path / "h")]) == 2
    assert "holds no episode log" in capsys.readouterr().err
    assert cli.main(["highd", str(tmp_path), "--out", str(tmp_path / "o"), "--recording", "x1"]) == 2
    assert "is not a recording number" in capsys.readouterr().err


def test_traffic_recorder_needs_an_episode_recorder() -> None:
    with pytest.raises(ConfigError, match=r"wrap it as TrafficRecorder\(EpisodeRecorder\(env, directory\)\)"):
        TrafficRecorder(gym.make("hwp/FollowingDriving-v0"))


def test_export_without_traffic_tables_keeps_ego_and_leader(round_trip, tmp_path: Path) -> None:
    root = round_trip[0]
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "episode-0000.parquet").write_bytes((root / "logs" / "driver-3" / "episode-0000.parquet").read_bytes())
    report = export_highd(logs, tmp_path / "h")
    assert report.episodes_without_traffic == ("episode-0000.parquet",)
    assert report.n_vehicles == 3  # the ego and two leaders
    with pytest.raises(LogFormatError, match="does not exist"):
        export_highd(tmp_path / "missing", tmp_path / "h2")
