"""``hwp sweep``: the TOML format, its errors, the tidy table, resuming, and identical backends."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from experiments.cli import main
from experiments.runner import load_manifest
from experiments.studies.sweep import load_sweep_config, parse_sweep_config, run_path, sweep_units
from hwp_env.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parents[3] / "docs" / "examples" / "sweep.toml"

SMALL = """
population = "random:2"
seed = 2
algorithms = ["P", "following"]
metrics = ["preference_distance", "lateral_error_m", "headway_error_s", "collision"]
[scenario]
stage_speeds_kmh = [100.0]
offset_magnitudes_m = [0.3, 0.5]
settle_s = 3.0
offset_hold_s = 1.0
offset_pause_s = 3.0
leaderless_s = 2.0
[pilot]
tau_s = 0.8
[grid.scenario]
lane_width_m = [3.5, 3.75]
[grid.pilot]
alpha = [0.5, 1.0]
"""


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.endswith(".timing.json")}  # wall times (docs/runner.md)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sweep")
    config = folder / "small.toml"
    config.write_text(SMALL)
    assert main(["sweep", str(config), "--out", str(folder / "out"), "--no-progress"]) == 0
    return config, folder / "out"


def test_the_example_config_parses_into_its_grid():
    config = load_sweep_config(EXAMPLE)
    assert len(config.scenario_points) == 4 and config.pilot_points == ((0.5, 1.0), (1.0, 1.0))
    assert config.scenario_grid_keys == ("lane_width_m", "traffic_density_veh_per_km")
    assert all(p["stage_speeds_kmh"] == [100.0] for p in config.scenario_points)
    profiles = [type("P", (), {"driver_id": str(i)})() for i in range(4)]
    units = sweep_units(config, profiles)
    assert len(units) == 4 * 4 * 5 and units[0].key == "0/s0000/P/0" and units[4].key == "0/s0000/following.p1/0"


@pytest.mark.parametrize("document, message", [
    ({}, r"the sweep config is empty; say at least what varies"),
    ({"grid": {"scenario": {"lane_width_m": ["3.5"]}}}, r"lane_width_m = '3.5' must be a real number"),
    ({"populaton": "table2"}, r"unknown sweep config key 'populaton'; did you mean 'population'\?"),
    ({"schema": "hwp.sweep/2"}, r"schema = 'hwp.sweep/2' is not supported; this hwp reads 'hwp.sweep/1'"),
    ({"grid": {"scenario": {"lane_width": [3.5]}}}, r"unknown grid.scenario key 'lane_width'; did you mean 'lane_width_m'"),
    ({"grid": {"scenario": {"lane_width_m": []}}}, r"grid.scenario.lane_width_m = \[\] must be a non-empty list"),
    ({"grid": {"scenario": {"lane_width_m": [9.0]}}}, r"lane_width_m = 9.0 is out of range \[3, 4.5\] m"),
    ({"scenario": {"lane_width_m": float("nan")}}, r"lane_width_m = nan must be finite"),
    ({"algorithms": ["P", "folowing"]}, r"unknown algorithm 'folowing'; did you mean 'following'\?"),
    ({"metrics": ["jerk"]}, r"unknown metric 'jerk'"),
    ({"algorithms": ["following"], "grid": {"pilot": {"alpha": [2.0]}}}, r"grid.pilot: following behaviour: alpha = 2.0 is out of range"),
    ({"pilot": {"alpha": 0.5}}, r"add 'following' to algorithms"),
    ({"grid": {"pilot": {"gain": [1]}}}, r"unknown grid.pilot key 'gain'"),
    ({"population": "random:3", "drivers": 5}, r"drivers = 5 must be an integer in \[1, 3\]"),
    ({"scenario": {"settle_s": 1.0}, "grid": {"scenario": {"settle_s": [2.0]}}}, r"'settle_s' is both fixed and in the grid"),
])
def test_bad_configs_name_the_problem(document, message):
    with pytest.raises(ConfigError, match=message):
        parse_sweep_config(document)


def test_the_table_is_tidy_with_one_row_per_point_driver_and_algorithm(small):
    _, out = small
    table = pd.read_csv(out / "sweep.csv")
    assert len(table) == 2 * 2 * 3
    assert list(table.columns[:8]) == ["point", "lane_width_m", "driver_id", "style", "algorithm", "pilot_alpha",
                                       "pilot_tau_s", "lateral_error_m"]
    assert {"preference_distance", "collision", "headway_error_stage0_s"} <= set(table.columns)
    assert "rms_jerk_mps3" not in table.columns  # only the metrics asked for
    following = table[table["algorithm"] == "following"]
    assert sorted(set(following["pilot_alpha"])) == [0.5, 1.0] and set(following["pilot_tau_s"]) == {0.8}
    assert set(table["lane_width_m"]) == {3.5, 3.75} and not table["collision"].any()
    manifest = load_manifest(out / "manifest.json")
    assert all(e["status"] == "complete" for e in manifest["units"])
    first = manifest["units"][0]
    assert first["files"][0]["path"] == "runs/s0000/driver-0/P.parquet"


def test_a_rerun_resumes_and_another_config_is_refused(small, tmp_path, capsys):
    config, out = small
    before = _snapshot(out)
    assert main(["sweep", str(config), "--out", str(out), "--no-progress"]) == 0
    assert "12 units: 0 run now (0 failed), 12 already complete" in capsys.readouterr().out
    assert _snapshot(out) == before
    other = tmp_path / "other.toml"
    other.write_text(SMALL.replace("seed = 2", "seed = 3"))
    assert main(["sweep", str(other), "--out", str(out), "--no-progress"]) == 2
    assert "holds another run" in capsys.readouterr().err
    assert _snapshot(out) == before


def test_two_local_workers_write_the_bytes_of_one(small, tmp_path):
    config, out = small
    assert main(["sweep", str(config), "--out", str(tmp_path / "w2"), "--workers", "2", "--no-progress"]) == 0
    assert _snapshot(tmp_path / "w2") == _snapshot(out)


def test_the_ray_backend_writes_the_bytes_of_the_local_backend(small, tmp_path):
    pytest.importorskip("ray")
    config, out = small
    assert main(["sweep", str(config), "--out", str(tmp_path / "ray"), "--backend", "ray", "--workers", "2",
                 "--no-progress"]) == 0
    assert _snapshot(tmp_path / "ray") == _snapshot(out)
    assert run_path(tmp_path / "ray", sweep_units(load_sweep_config(config), [type("P", (), {"driver_id": "1"})()])[0]).is_file()
