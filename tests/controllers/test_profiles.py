from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from hwp_env.units import KMH
from controllers.profiles import (
    PROFILES_SCHEMA,
    DriverProfile,
    FrozenMapping,
    get_profile,
    load_profiles,
    save_profiles,
    table2_profiles,
)
from hwp_env.errors import ConfigError, DataFormatError

HEADWAYS = {90: 2.23, 100: 2.80, 110: 3.50, 120: 3.46}


def _driver(**overrides: Any) -> dict[str, Any]:
    entry = {
        "driver_id": "0",
        "style": "unaffected",
        "time_headway_s": {"90": 2.23, "100": 2.80, "110": 3.50, "120": 3.46},
        "alpha": 0.0,
        "tau_s": 0.0,
    }
    entry.update(overrides)
    return entry


def _write(tmp_path: Path, document: Any) -> Path:
    path = tmp_path / "profiles.json"
    path.write_text(json.dumps(document) if not isinstance(document, str) else document)
    return path


def _doc(*drivers: dict[str, Any]) -> dict[str, Any]:
    return {"schema": PROFILES_SCHEMA, "drivers": list(drivers)}


def test_profile_is_frozen_hashable_and_normalised() -> None:
    profile = DriverProfile("7", "affected", {120: 3.51, 90: 2.44}, 0.869, 1.263)
    assert list(profile.time_headway_s) == [90, 120]
    assert profile.time_headway_s[120] == 3.51
    assert isinstance(profile.time_headway_s, FrozenMapping)
    same = DriverProfile("7", "affected", {90: 2.44, 120: 3.51}, 0.869, 1.263)
    assert hash(profile) == hash(same) and profile == same
    with pytest.raises(AttributeError):
        profile.alpha = 0.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        profile.time_headway_s[90] = 1.0  # type: ignore[index]
    assert profile.personal_headway.at(105 * KMH) == pytest.approx((2.44 + 3.51) / 2)


def test_round_trip(tmp_path: Path) -> None:
    profiles = [
        DriverProfile("a", "unaffected", HEADWAYS, 0.0, 0.0),
        DriverProfile(
            "b", "affected", {90: 1.5}, 0.913, 1.03,
            extra={"idm": {"max_accel_mps2": 0.8}, "true_alpha": [0.9, None], "note": "x"},
        ),
    ]
    path = tmp_path / "out.json"
    save_profiles(profiles, path)
    loaded = load_profiles(path)
    assert loaded == profiles
    assert loaded[1].extra["idm"]["max_accel_mps2"] == 0.8
    assert loaded[1].extra["true_alpha"] == (0.9, None)
    document = json.loads(path.read_text())
    assert document["schema"] == PROFILES_SCHEMA
    assert document["drivers"][0]["time_headway_s"] == {
        "90": 2.23, "100": 2.8, "110": 3.5, "120": 3.46
    }
    assert "extra" not in document["drivers"][0]
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]  # no temp file left behind


def test_save_replaces_existing_file(tmp_path: Path) -> None:
    path = tmp_path / "out.json"
    path.write_text("old")
    save_profiles(table2_profiles()[:2], path)
    assert [p.driver_id for p in load_profiles(path)] == ["0", "1"]


def test_save_rejects_duplicates(tmp_path: Path) -> None:
    profile = DriverProfile("a", "unaffected", HEADWAYS, 0.0, 0.0)
    with pytest.raises(ConfigError, match=r"duplicate driver_id 'a'"):
        save_profiles([profile, profile], tmp_path / "out.json")
    assert not (tmp_path / "out.json").exists()


def test_table2_values() -> None:
    profiles = table2_profiles()
    assert [p.driver_id for p in profiles] == [str(i) for i in range(16)]
    driver1 = profiles[1]
    assert dict(driver1.time_headway_s) == {90: 1.50, 100: 1.11, 110: 0.85, 120: 1.25}
    assert (driver1.tau_s, driver1.alpha, driver1.style) == (1.030, 0.913, "affected")
    driver0 = profiles[0]
    assert dict(driver0.time_headway_s) == HEADWAYS
    assert (driver0.tau_s, driver0.alpha, driver0.style) == (0.0, 0.0, "unaffected")
    driver13 = profiles[13]
    assert dict(driver13.time_headway_s) == {90: 1.78, 100: 2.07, 110: 2.22, 120: 2.53}
    assert (driver13.tau_s, driver13.alpha, driver13.style) == (1.293, 0.793, "affected")
    affected = {p.driver_id for p in profiles if p.style == "affected"}
    assert affected == {"1", "3", "4", "5", "7", "9", "12", "13"}  # half the drivers (Fig. 9)
    assert all(p.alpha == 0.0 and p.tau_s == 0.0 for p in profiles if p.style == "unaffected")
    assert table2_profiles() is not profiles  # callers get their own list


def test_get_profile() -> None:
    profiles = table2_profiles()
    assert get_profile(profiles, "3").alpha == 0.367
    with pytest.raises(ConfigError, match=r"unknown driver_id '99'; available: '0', '1'"):
        get_profile(profiles, "99")


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"driver_id": ""}, r"driver_id = '' must be a non-empty string"),
        ({"style": "calm"}, r"driver '3': style = 'calm' is not one of"),
        ({"time_headway_s": {110: -1.0}},
         r"driver '3': time_headway_s\['110'\] = -1.0 is out of range \(0, 10\] s"),
        ({"time_headway_s": {110: 12.0}}, r"time_headway_s\['110'\] = 12.0 is out of range"),
        ({"time_headway_s": {110: float("nan")}},
         r"time_headway_s\['110'\] = nan must be finite"),
        ({"time_headway_s": {}}, r"driver '3': time_headway_s must be a non-empty mapping"),
        ({"time_headway_s": {"90": 1.0}}, r"time_headway_s key '90' must be an integer band"),
        ({"time_headway_s": {0: 1.0}}, r"band 0 km/h is out of range \(0, 250\] km/h"),
        ({"alpha": 1.5}, r"driver '3': alpha = 1.5 is out of range \[-1, 1\]"),
        ({"tau_s": -0.5}, r"driver '3': tau_s = -0.5 is out of range \[0, 2\] s"),
        ({"tau_s": "1"}, r"driver '3': tau_s = '1' must be a real number"),
        ({"extra": {"x": {1, 2}}}, r"driver '3': extra\['x'\] = .* is not a JSON value"),
        ({"extra": {"x": float("inf")}}, r"extra\['x'\] = inf must be finite"),
    ],
)
def test_profile_validation(kwargs: dict[str, Any], pattern: str) -> None:
    args = {"driver_id": "3", "style": "affected", "time_headway_s": HEADWAYS,
            "alpha": 0.367, "tau_s": 0.628, **kwargs}
    with pytest.raises(ConfigError, match=pattern):
        DriverProfile(**args)


def test_load_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match=r"nope.json: profile file not found"):
        load_profiles(tmp_path / "nope.json")


def test_load_not_json(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match=r"profiles.json: not valid JSON"):
        load_profiles(_write(tmp_path, "{drivers: [}"))


@pytest.mark.parametrize(
    ("document", "pattern"),
    [
        ({"schema": "hwp.profiles/2", "drivers": []},
         r"unknown profile schema: found schema 'hwp.profiles/2', expected 'hwp.profiles/1'"),
        ({"drivers": []}, r"found no 'schema' key, expected 'hwp.profiles/1'"),
        ([1, 2], r"expected a JSON object with 'schema' and 'drivers', got list"),
        ({"schema": PROFILES_SCHEMA}, r"missing field 'drivers'"),
        ({"schema": PROFILES_SCHEMA, "drivers": [], "version": 1},
         r"unknown top-level key 'version'"),
    ],
)
def test_load_document_errors(tmp_path: Path, document: Any, pattern: str) -> None:
    with pytest.raises(DataFormatError, match=pattern):
        load_profiles(_write(tmp_path, document))


@pytest.mark.parametrize(
    ("driver", "pattern"),
    [
        ({k: v for k, v in _driver().items() if k != "alpha"},
         r"driver '0': missing field 'alpha'"),
        ({k: v for k, v in _driver().items() if k != "driver_id"},
         r"drivers\[0\]: missing field 'driver_id'"),
        (_driver(gain=1.0), r"driver '0': unknown key 'gain'; valid: driver_id, style, time_headway_s, alpha, tau_s, extra \(put additional data under 'extra'\)"),
        (_driver(time_headway_s={"90": 2.0, "fast": 1.0}), r"time_headway_s key 'fast' must be"),
        (_driver(time_headway_s=[2.0]), r"time_headway_s must be an object"),
        (_driver(driver_id=3), r"driver_id = 3 must be a string, e.g. \"3\""),
        (_driver(tau_s=4.0), r"profiles.json: driver '0': tau_s = 4.0 is out of range \[0, 2\] s"),
        (_driver(time_headway_s={"110": -1.0}),
         r"driver '0': time_headway_s\['110'\] = -1.0 is out of range \(0, 10\] s"),
        (_driver(style=None), r"driver '0': style = None is not one of"),
        (_driver(extra=[1]), r"driver '0': extra must be a JSON object"),
        ("driver", r"drivers\[0\] must be a JSON object, got str"),
    ],
)
def test_load_driver_errors(tmp_path: Path, driver: Any, pattern: str) -> None:
    with pytest.raises(DataFormatError, match=pattern):
        load_profiles(_write(tmp_path, _doc(driver)))


def test_load_duplicate_ids(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match=r"profiles.json: duplicate driver_id '0'"):
        load_profiles(_write(tmp_path, _doc(_driver(), _driver())))


def test_load_keeps_extra(tmp_path: Path) -> None:
    loaded = load_profiles(_write(tmp_path, _doc(_driver(extra={"idm": {"s0_m": 2.0}}))))
    assert loaded[0].extra == {"idm": {"s0_m": 2.0}}
