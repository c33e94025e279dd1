"""hwp import-drive and hwp import-gaze: the documented CSVs, their errors, and the round trip
of our own env's logs through the CSVs into the same ``hwp personalize`` profiles."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controllers.profiles import load_profiles
from experiments.cli import main
from experiments.data.import_drive import CaseOptions, export_drive_csv, import_drive
from experiments.data.import_gaze import export_gaze_csv, import_gaze
from experiments.studies.manual import run_manual_experiment
from experiments.studies.reproduce import QUICK_CONFIGS
from hwp_env.aoi_layout import default_layout, load_layout
from hwp_env.errors import ConfigError, DataFormatError
from hwp_env.logs import GAZE_AOIS, GAZE_SCHEMA, load_episode, load_table

PAUSE_S = QUICK_CONFIGS["following"]["offset_pause_s"]


@pytest.fixture(scope="module")
def manual(tmp_path_factory):
    out = tmp_path_factory.mktemp("manual")
    run_manual_experiment(out, "table2", 0, progress=False, scenario_configs=QUICK_CONFIGS, max_drivers=2)
    assert main(["personalize", str(out), "--out", str(out / "profiles.json")]) == 0
    return out


def _round_trip(manual: Path, root: Path, *, markers: bool) -> Path:
    for d in ("0", "1"):
        folder = manual / "logs" / f"driver-{d}"
        drive_csv, gaze_csv = root / f"drive-{d}.csv", root / f"gaze-{d}.csv"
        export_drive_csv(load_episode(folder / "following.parquet"), drive_csv, markers=markers)
        export_gaze_csv(load_table(folder / "following.gaze.parquet", GAZE_SCHEMA), gaze_csv, tracker_offset_s=512.25)
        log = root / "imported" / d / "following.parquet"
        assert main(["import-drive", str(drive_csv), "--driver-id", d, "--case-pause-s", str(PAUSE_S),
                     "--out", str(log)]) == 0
        assert main(["import-gaze", str(gaze_csv), "--drive", str(log),
                     "--out", str(log.with_name("following.gaze.parquet"))]) == 0
    assert main(["personalize", str(root / "imported"), "--out", str(root / "profiles.json")]) == 0
    return root / "profiles.json"


def test_round_trip_with_markers_gives_the_same_profiles(manual, tmp_path):
    ours = load_profiles(manual / "profiles.json")
    imported = load_profiles(_round_trip(manual, tmp_path, markers=True))
    for a, b in zip(ours, imported, strict=True):
        assert (a.driver_id, a.style, a.alpha, a.tau_s) == (b.driver_id, b.style, b.alpha, b.tau_s)
        assert dict(a.time_headway_s) == dict(b.time_headway_s)
    gaze = load_table(tmp_path / "imported" / "0" / "following.gaze.parquet", GAZE_SCHEMA)
    original = load_table(manual / "logs" / "driver-0" / "following.gaze.parquet", GAZE_SCHEMA)
    assert np.array_equal(gaze.data["aoi"], original.data["aoi"])
    assert gaze.data["time_s"].to_numpy() == pytest.approx(original.data["time_s"].to_numpy(), abs=1e-9)


def test_cases_found_without_markers(manual, tmp_path):
    ours = {p.driver_id: p for p in load_profiles(manual / "profiles.json")}
    imported = load_profiles(_round_trip(manual, tmp_path, markers=False))
    truth = load_episode(manual / "logs" / "driver-0" / "following.parquet").metadata["cases"]
    found = load_episode(tmp_path / "imported" / "0" / "following.parquet").metadata["cases"]
    assert [(c["stage_index"], c["offset_index"], c["direction"], c["start_s"]) for c in found] == \
        [(c["stage_index"], c["offset_index"], c["direction"], c["start_s"]) for c in truth]
    # windows end where the leader stops moving back plus the pause: at most 3 samples early
    assert max(abs(f["end_s"] - t["end_s"]) for f, t in zip(found, truth)) <= 0.061
    assert max(abs(f["magnitude_m"] - t["magnitude_m"]) for f, t in zip(found, truth)) < 0.005
    for b in imported:
        a = ours[b.driver_id]
        assert (a.style, a.tau_s) == (b.style, b.tau_s)
        assert b.alpha == pytest.approx(a.alpha, abs=1e-4)
        assert b.time_headway_s[90] == pytest.approx(a.time_headway_s[90], abs=1e-3)


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


HEADER = "time_s,ego_lateral_offset_m,ego_speed_mps,leader_lateral_offset_m,leader_speed_mps,gap_m\n"


def _steady_drive(tmp_path: Path, seconds: float = 20.0) -> Path:
    """A drive log of steady following at 25 m/s, 40 m behind the leader, sampled at 10 Hz."""
    rows = "".join(f"{0.1 * i:.1f},0,25,0,25,40\n" for i in range(int(seconds * 10) + 1))
    log = tmp_path / "d.parquet"
    import_drive(_write(tmp_path / "steady.csv", HEADER + rows), log, driver_id="p1")
    return log


@pytest.mark.parametrize(("rows", "message"), [
    ("0,0,25,0,25,40\n0.1,0,abc,0,25,40\n", "column 'ego_speed_mps', row 3: 'abc' is not a number"),
    ("0,0,25,0,25,40\n0.1,0,25,,25,40\n", "column 'leader_lateral_offset_m', row 3: the leader's offset, speed"),
    ("0,0,25,0,25,40\n0.1,0,25,0,25,40\n0.2,0,25,0,25,40\n0.4,0,25,0,25,40\n",
     "column 'time_s', row 5: the drive is not sampled"),
    ("0,,25,0,25,40\n0.1,0,25,0,25,40\n", "column 'ego_lateral_offset_m', row 2: the cell is empty"),
])
def test_drive_csv_errors_name_file_column_row(tmp_path, rows, message):
    csv = _write(tmp_path / "drive.csv", HEADER + rows)
    with pytest.raises(DataFormatError) as err:
        import_drive(csv, tmp_path / "out.parquet", driver_id="x")
    assert str(err.value).startswith(f"{csv}: {message}")
    assert not (tmp_path / "out.parquet").exists()


def test_drive_csv_missing_column_and_sync_event(tmp_path):
    csv = _write(tmp_path / "drive.csv", "time_s,ego_speed_mps\n0,1\n")
    with pytest.raises(DataFormatError, match=r"no column 'ego_lateral_offset_m' \(columns: time_s, ego_speed_mps\)"):
        import_drive(csv, tmp_path / "out.parquet", driver_id="x")
    rows = "".join(f"{0.1 * i:.1f},0,25,0,25,40,{'sync' if i == 3 else ''}\n" for i in range(101))
    csv = _write(tmp_path / "sync.csv", HEADER.replace("\n", ",event\n") + rows)
    log = import_drive(csv, tmp_path / "sync.parquet", driver_id="x", case_options=CaseOptions())
    assert log.metadata["sync_time_s"] == pytest.approx(0.3)
    assert log.metadata["cases"] == [] and log.metadata["scenario"] == "free"


def test_gaze_from_screen_coordinates_synchronised(tmp_path):
    drive = _write(tmp_path / "drive.csv", HEADER.replace("\n", ",event\n") +
                   "".join(f"{0.05 * i:g},0,25,0,25,40,{'sync' if i == 20 else ''}\n" for i in range(201)))
    log = tmp_path / "d.parquet"
    import_drive(drive, log, driver_id="p1")  # sync event at drive time 1.0 s
    # tracker clock (20 Hz): sync at 101.0 s, so tracker 100.0 s is drive 0 s; 99.95 s lies before the drive
    gaze = _write(tmp_path / "gaze.csv", "time_s,x_px,y_px,event\n99.95,960,300,\n100.0,960,300,\n"
                  "100.05,960,1000,\n101.0,,,sync\n101.05,30,540,\n101.1,,,\n101.15,400,700,\n")
    out = tmp_path / "d.gaze.parquet"
    result = import_gaze(gaze, out, log)
    assert result.data["time_s"].to_numpy() == pytest.approx([0.0, 0.05, 1.05, 1.15], abs=1e-9)
    assert [GAZE_AOIS[c] for c in result.data["aoi"]] == ["front", "panel", "other", "lane_markers"]
    src = result.metadata["source"]
    assert (src["shift_s"], src["dropped_no_gaze"], src["dropped_outside_drive"]) == (-100.0, 1, 1)
    assert result.metadata["driver_id"] == "p1" and result.metadata["episode_file"] == "d.parquet"


def test_gaze_errors(tmp_path):
    log = _steady_drive(tmp_path)
    bad = _write(tmp_path / "g1.csv", "time_s,aoi,event\n0,,sync\n0.1,mirror,\n")
    with pytest.raises(DataFormatError, match=r"g1.csv: column 'aoi', row 3: 'mirror' is not an AOI"):
        import_gaze(bad, tmp_path / "d.gaze.parquet", log)
    nosync = _write(tmp_path / "g2.csv", "time_s,aoi\n0,front\n0.05,front\n")
    with pytest.raises(DataFormatError, match=r"g2.csv: no row with event 'sync' and no --gaze-sync-s"):
        import_gaze(nosync, tmp_path / "d.gaze.parquet", log)
    assert import_gaze(nosync, tmp_path / "d.gaze.parquet", log, gaze_sync_s=0.0).data["aoi"].tolist() == [1, 1]
    with pytest.raises(ConfigError, match=r"must be named \*.gaze.parquet and lie in the folder of its drive"):
        import_gaze(nosync, tmp_path / "elsewhere.parquet", log, gaze_sync_s=0.0)


def test_default_layout_round_trips_through_toml(tmp_path):
    layout = default_layout()
    assert [r.name for r in layout.regions][:3] == ["rear_mirror", "left_mirror", "right_mirror"]
    path = _write(tmp_path / "layout.toml", layout.to_toml())
    assert load_layout(path) == layout
    broken = _write(tmp_path / "bad.toml", layout.to_toml().replace('aoi = "panel"', 'aoi = "dashboard"'))
    with pytest.raises(ConfigError, match=r"regions\[3\]: aoi = 'dashboard' is not one of panel, front"):
        load_layout(broken)
