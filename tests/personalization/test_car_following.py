"""Loaders of the FHWA and generic car-following formats, and their errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hwp_env.errors import ConfigError, DataFormatError
from personalization.car_following import load_pair, load_pairs, save_generic_csv

DATA = Path(__file__).resolve().parents[1] / "data" / "fhwa"


def test_fhwa_directory_loads_pairs_with_drivers() -> None:
    pairs = load_pairs([DATA])
    assert len(pairs) == 7
    drivers = {p.driver_id for p in pairs}
    assert drivers == {"run-20-veh-30", "run-18-veh-32", "run-19-veh-78"}
    pair = next(p for p in pairs if p.pair_id == "run-20-veh-30-pair-2030")
    assert pair.vehicle_length_m == 5.0
    assert pair.duration_s == pytest.approx(25.0)
    np.testing.assert_allclose(
        pair.gap_m, pair.leader_position_m - pair.follower_position_m - 5.0, atol=1e-9
    )


def test_generic_roundtrip(tmp_path: Path) -> None:
    pair = load_pair(DATA / "run-18-veh-32-pair-1691.csv")
    save_generic_csv(pair, tmp_path / "mine.csv")
    again = load_pair(tmp_path / "mine.csv")
    assert again.driver_id == pair.driver_id and again.pair_id == "mine"
    np.testing.assert_allclose(again.gap_m, pair.gap_m)
    assert again.vehicle_length_m == pytest.approx(5.0)


def _generic(tmp_path: Path, **changes: object) -> Path:
    n = 20
    t = np.arange(n) * 0.1
    frame = pd.DataFrame(
        {
            "time_s": t,
            "leader_position_m": 50.0 + 20.0 * t,
            "leader_speed_mps": np.full(n, 20.0),
            "follower_position_m": 20.0 * t,
            "follower_speed_mps": np.full(n, 20.0),
        }
    )
    for key, value in changes.items():
        if value is None:
            frame = frame.drop(columns=key)
        else:
            frame[key] = value
    path = tmp_path / "pair.csv"
    frame.to_csv(path, index=False)
    return path


def test_generic_without_gap_uses_vehicle_length(tmp_path: Path) -> None:
    pair = load_pair(_generic(tmp_path), vehicle_length_m=4.5)
    np.testing.assert_allclose(pair.gap_m, 45.5)
    assert pair.driver_id == "pair"
    with pytest.raises(ConfigError, match=r"vehicle_length_m = -1.0 is out of range \[0, inf\) m"):
        load_pair(_generic(tmp_path), vehicle_length_m=-1.0)


def test_missing_column(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match=r"pair\.csv: missing column\(s\) leader_speed_mps"):
        load_pair(_generic(tmp_path, leader_speed_mps=None))


def test_non_monotonic_time(tmp_path: Path) -> None:
    t = np.arange(20) * 0.1
    t[5] = t[4]
    with pytest.raises(DataFormatError, match="time_s is not strictly increasing at line 7"):
        load_pair(_generic(tmp_path, time_s=t))


def test_nan(tmp_path: Path) -> None:
    speed = np.full(20, 20.0)
    speed[3] = np.nan
    with pytest.raises(DataFormatError, match="column follower_speed_mps line 5 .* not a finite"):
        load_pair(_generic(tmp_path, follower_speed_mps=speed))


def test_negative_spacing(tmp_path: Path) -> None:
    gap = np.full(20, 45.0)
    gap[2] = -1.0
    with pytest.raises(DataFormatError, match="negative spacing -1.000 m in gap_m at line 4"):
        load_pair(_generic(tmp_path, gap_m=gap))


def test_negative_spacing_fhwa(tmp_path: Path) -> None:
    frame = pd.read_csv(DATA / "run-19-veh-78-pair-2003.csv")
    frame.loc[10, "spacing"] = -0.5
    frame.loc[10, "xFollowerReal"] = frame.loc[10, "xLeaderReal"] - 4.5
    path = tmp_path / "run-1-veh-2-pair-3.csv"
    frame.to_csv(path, index=False)
    with pytest.raises(DataFormatError, match="negative spacing .* in spacing at line 12"):
        load_pair(path)


def test_gap_inconsistent_with_positions(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match="gap column disagrees with the positions"):
        load_pair(_generic(tmp_path, gap_m=np.linspace(40.0, 50.0, 20)))


def test_unreadable_and_missing_paths(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match="no such file or directory"):
        load_pairs([tmp_path / "nope"])
    with pytest.raises(DataFormatError, match="directory holds no"):
        load_pairs([tmp_path])
    bad = tmp_path / "empty.csv"
    bad.write_text("")
    with pytest.raises(DataFormatError, match="not a readable CSV"):
        load_pair(bad)


def test_too_few_rows(tmp_path: Path) -> None:
    path = _generic(tmp_path)
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:2]) + "\n")
    with pytest.raises(DataFormatError, match="at least 2 samples"):
        load_pair(path)


FHWA_FILE = DATA / "run-18-veh-32-pair-1691.csv"


def test_header_only_file_says_it_has_no_rows(tmp_path: Path) -> None:
    path = tmp_path / "run-1-veh-1-pair-1.csv"
    path.write_text(FHWA_FILE.read_text().splitlines()[0] + "\n")
    with pytest.raises(DataFormatError) as err:
        load_pair(path)
    assert str(err.value) == (f"{path}: header only, no data rows; a car-following pair needs at least 2 "
                              "samples (and 15 s to be calibrated)")


def test_time_error_prints_plain_numbers(tmp_path: Path) -> None:
    lines = FHWA_FILE.read_text().splitlines()
    path = tmp_path / "run-1-veh-1-pair-1.csv"
    path.write_text("\n".join([*lines[:6], lines[3], *lines[6:]]) + "\n")
    with pytest.raises(DataFormatError) as err:
        load_pair(path)
    assert str(err.value) == (f"{path}: column timestamp is not strictly increasing at line 7 (12.1 then 11.9); "
                              "sort the rows by time and drop duplicate samples")


def test_semicolon_file_with_decimal_commas_loads_like_the_original(tmp_path: Path) -> None:
    path = tmp_path / FHWA_FILE.name
    path.write_text("".join(";".join(c.replace(".", ",") for c in line.split(",")) + "\n"
                            for line in FHWA_FILE.read_text().splitlines()))
    dots = tmp_path / "dots" / FHWA_FILE.name
    dots.parent.mkdir()
    dots.write_text(FHWA_FILE.read_text().replace(",", ";"))
    original = load_pair(FHWA_FILE)
    for european in (load_pair(path), load_pair(dots)):
        assert european.pair_id == original.pair_id and european.driver_id == original.driver_id
        for name in ("time_s", "gap_m", "leader_speed_mps", "follower_position_m"):
            np.testing.assert_array_equal(getattr(european, name), getattr(original, name))


def test_directory_with_csvs_only_in_subfolders_names_them(tmp_path: Path) -> None:
    (tmp_path / "HV").mkdir()
    (tmp_path / "HV" / FHWA_FILE.name).write_text(FHWA_FILE.read_text())
    with pytest.raises(DataFormatError) as err:
        load_pairs([tmp_path])
    assert str(err.value) == (f"{tmp_path}: no *.csv directly in this directory, 1 in 1 subfolder(s); pass the "
                              f"subfolder(s) instead, e.g. {tmp_path / 'HV'} (subfolders are not searched)")
    assert len(load_pairs([tmp_path / "HV"])) == 1
