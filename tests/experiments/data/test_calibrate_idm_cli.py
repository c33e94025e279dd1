"""``hwp calibrate-idm`` on the test copies of the FHWA pairs."""

from __future__ import annotations

import argparse
import json
import warnings
from dataclasses import asdict
from pathlib import Path

import pandas as pd
import pytest

from controllers.profiles import load_profiles
from experiments.cli import main
from experiments.data import calibrate_idm
from hwp_env.errors import ConfigError, DataFormatError
from hwp_env.io import OutputError
from personalization.car_following import load_pair, load_pairs, save_generic_csv
from personalization.identifiability import at_bound
from personalization.idm_calibration import IDMCalibrator
from personalization.idm_simulation import SIM_NAMES

DATA = Path(__file__).resolve().parents[2] / "data" / "fhwa"
PAIRS = [DATA / f"run-20-veh-30-pair-{i}.csv" for i in (2030, 2082)] + [
    DATA / "run-19-veh-78-pair-1936.csv"
]


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="hwp")
    calibrate_idm.register(parser.add_subparsers(dest="command"))
    return parser.parse_args(argv)


def test_command_writes_profiles_summary_table_and_figure(tmp_path: Path) -> None:
    out = tmp_path / "idm.json"
    ns = _parse(["calibrate-idm", *map(str, PAIRS), "--out", str(out), "--workers", "2", "--validate",
                 "--min-duration", "0"])
    assert ns.func(ns) == 0
    profiles = {p.driver_id: p for p in load_profiles(out)}
    assert set(profiles) == {"run-20-veh-30", "run-19-veh-78"}
    driver = profiles["run-20-veh-30"]
    assert driver.style == "unaffected" and driver.alpha == 0.0 and driver.tau_s == 0.0
    idm = driver.extra["idm"]
    assert 1.0 <= idm["accel_exponent"] <= 8.0 and 0.0 < idm["rmspe"] < 0.2
    assert 0.0 <= idm["reaction_time_s"] <= 2.0
    # Each pair's entry is exactly the library's fit with the command's seed (not just in range).
    pair = load_pair(PAIRS[0])
    direct = IDMCalibrator(fit_exponent=True, fit_reaction_time=True, random_state=0).fit(pair)
    written = driver.extra["idm_per_pair"][pair.pair_id]
    assert {k: written[k] for k in asdict(direct.params_)} == asdict(direct.params_)
    assert written["reaction_time_s"] == direct.reaction_time_s_ and written["rmspe"] == direct.rmspe_
    assert set(driver.extra["idm_per_pair"]) == {"run-20-veh-30-pair-2030", "run-20-veh-30-pair-2082"}
    assert driver.extra["time_headway_source"] == "steady_following_rule"
    # The 1 s pair has no steady following: one band from the calibrated IDM.
    assert profiles["run-19-veh-78"].extra["time_headway_source"] == "idm_equilibrium"
    table = pd.read_csv(tmp_path / "idm-pairs.csv")
    assert len(table) == 3 and {"rmspe", "tp_only_rmspe", "time_headway_s"} <= set(table)
    summary = (tmp_path / "idm.md").read_text()
    assert "held-out pair" in summary and "idm-spacing.png" in summary
    assert (tmp_path / "idm-spacing.png").read_bytes()[:4] == b"\x89PNG"
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind
    json.loads(out.read_text())


def test_bad_inputs_raise_user_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--workers 0"):
        calibrate_idm.run(calibrate_idm.CalibrateIdmArgs(paths=[str(PAIRS[0])], out=str(tmp_path / "a.json"), workers=0))
    (tmp_path / "file").write_text("")
    with pytest.raises(OutputError, match=r"cannot write .*file/a.json: .*file is a file, not a folder"):
        calibrate_idm.run(calibrate_idm.CalibrateIdmArgs(paths=[str(PAIRS[0])], out=str(tmp_path / "file" / "a.json")))
    with pytest.raises(DataFormatError, match="no such file"):
        calibrate_idm.run(calibrate_idm.CalibrateIdmArgs(paths=[str(tmp_path / "none.csv")], out=str(tmp_path / "a.json")))


def _cut(tmp_path: Path, source: Path, rows: int) -> Path:
    path = tmp_path / source.name
    path.write_text("\n".join(source.read_text().splitlines()[: rows + 1]) + "\n")
    return path


def test_a_pair_too_short_to_identify_the_idm_is_refused(tmp_path: Path) -> None:
    short = _cut(tmp_path, DATA / "run-18-veh-32-pair-1691.csv", 3)
    with pytest.raises(DataFormatError) as err:
        calibrate_idm.run(calibrate_idm.CalibrateIdmArgs(paths=[str(short)], out=str(tmp_path / "a.json")))
    assert str(err.value) == (
        f"{short}: pair is 0.2 s long; the IDM needs at least 15 s of car following to identify its parameters "
        "(docs/calibration.md); pass a longer recording (or lower --min-duration at your own risk)")
    assert not (tmp_path / "a.json").exists()
    with pytest.raises(DataFormatError) as err:
        calibrate_idm.long_enough(load_pairs([short, PAIRS[2]]), 15.0)
    assert str(err.value) == (
        f"all 2 pairs are shorter than 15 s (longest 1.0 s, {PAIRS[2]}); the IDM needs at least 15 s of car "
        "following to identify its parameters (docs/calibration.md); pass longer recordings (or lower "
        "--min-duration at your own risk)")


def test_identifiability_flags_profile_and_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "idm.json"
    # The generic format without driver_id: the driver id is the pair id (the file stem),
    # and the driver's joint fit and the pair's fit are still reported apart.
    generic = tmp_path / "run-20-veh-30-pair-2082.csv"
    save_generic_csv(load_pair(PAIRS[1]), generic)
    pd.read_csv(generic).drop(columns="driver_id").to_csv(generic, index=False)
    ns = _parse(["calibrate-idm", str(generic), str(PAIRS[2]), "--out", str(out), "--identifiability",
                 "--bootstrap", "2", "--no-progress"])
    assert ns.func(ns) == 0
    assert capsys.readouterr().err == (
        "hwp calibrate-idm: warning: 1 of 2 pairs are shorter than 15 s and are left out: the IDM needs at least "
        "15 s of car following to identify its parameters (docs/calibration.md)\n")
    (profile,) = load_profiles(out)
    assert profile.driver_id == "run-20-veh-30-pair-2082"
    idm, per_pair = profile.extra["idm"], profile.extra["idm_per_pair"]["run-20-veh-30-pair-2082"]
    assert "interval_90" not in idm  # the joint fit is not bootstrapped
    check = idm["standard_check"]
    assert set(check) == {"headway_90_s", "headway_120_s", "follows_120", "collision", "min_gap_brake_m",
                          "max_decel_mps2", "implausible"}
    assert set(per_pair["interval_90"]) == set(SIM_NAMES)  # delta and tau fitted by default
    for lo, hi in per_pair["interval_90"].values():
        assert lo <= hi
    # Every parameter on a bound is named, with its reason, in the profile and the table.
    on_bound = at_bound(per_pair, list(SIM_NAMES))
    assert set(on_bound) <= set(per_pair["not_identified"])
    table = pd.read_csv(tmp_path / "idm-pairs.csv")
    assert list(table["pair_id"]) == ["run-20-veh-30-pair-2082"]
    assert str(table["not_identified"].fillna("")[0]).split() == list(per_pair["not_identified"])
    assert {"check_implausible", "time_headway_s_lo90", "time_headway_s_hi90"} <= set(table)
    text = (tmp_path / "idm-identifiability.md").read_text()
    assert text.startswith("# Identifiability of the IDM parameters (1 pair)\n")
    assert "| time_headway_s |" in text and "## Pairs >= 15 s (1)" in text
    summary = (tmp_path / "idm.md").read_text()
    assert "| not identified | headway 90 km/h [s] | implausible |" in summary
    assert f"| {', '.join(profile.extra['idm']['not_identified']) or '-'} | " in summary


def test_duration_study_writes_the_table(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import personalization.identifiability as ident

    monkeypatch.setattr(ident, "STUDY_MIN_PAIR_S", 20.0)
    monkeypatch.setattr(ident, "STUDY_DURATIONS_S", (3.0,))
    args = calibrate_idm.CalibrateIdmArgs(paths=[str(DATA / "run-18-veh-32-pair-1691.csv"), str(PAIRS[2])],
                                          out=str(tmp_path / "idm.json"), duration_study=True,
                                          fit_exponent=False, fit_reaction_time=False)
    result = calibrate_idm.run(args)
    rows = pd.read_csv(tmp_path / "idm-duration-study.csv")
    assert list(rows["duration_s"]) == [3.0, pytest.approx(20.2)] and list(rows["whole"]) == [False, True]
    text = (tmp_path / "idm-duration-study.md").read_text()
    assert text.startswith("# Pairs cut shorter (1 pair >= 20 s, first D seconds refitted)\n")
    assert "| 3 | " in text and result["outputs"][0] == tmp_path / "idm-duration-study.md"
    monkeypatch.setattr(ident, "STUDY_MIN_PAIR_S", 45.0)
    with pytest.raises(DataFormatError, match=r"^--duration-study needs pairs of at least 45 s to cut; none was given$"):
        calibrate_idm.run(args)


def _altered(tmp_path: Path, name: str, change) -> Path:
    frame = pd.read_csv(DATA / "run-18-veh-32-pair-1691.csv")
    change(frame)
    path = tmp_path / name
    frame.to_csv(path, index=False)
    return path


def _kmh(frame: pd.DataFrame) -> None:
    frame["vLeaderReal"] *= 3.6
    frame["vFollowerReal"] *= 3.6


def _huge(frame: pd.DataFrame) -> None:
    frame.loc[50, "vFollowerReal"] = 1e308


def _ms(frame: pd.DataFrame) -> None:
    frame["timestamp"] = (frame["timestamp"] * 1000).round()


@pytest.mark.parametrize(("change", "message"), [
    pytest.param(_kmh, "column 'vLeaderReal' is 3.6 times the derivative of 'xLeaderReal' (median over 202 steps; "
                       "row 89: 97.6644 m/s against 27.142 m/s); 'vLeaderReal' looks like km/h: divide it by 3.6 to "
                       "get m/s", id="kmh"),
    pytest.param(_huge, "column 'vFollowerReal', row 52: 1e+308 m/s is above the plausible 0 to 70 m/s (252 km/h, "
                        "faster than road traffic); check the column's unit (m/s)", id="1e308"),
    pytest.param(_ms, "column 'timestamp': the median step 100 s is 0.01 Hz, outside the plausible 1-1000 Hz of a "
                      "car-following pair (trajectory data is sampled at 1-1000 Hz); the times look like "
                      "milliseconds: divide them by 1000 to get seconds", id="time-in-ms"),
])
def test_implausible_pairs_are_refused_before_any_fit_and_without_warnings(tmp_path, capsys, change, message):
    pair = _altered(tmp_path, "run-18-veh-32-pair-1.csv", change)
    out = tmp_path / "p.json"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # 1e308 speeds used to overflow in the simulation
        assert main(["calibrate-idm", str(pair), "--out", str(out), "--no-progress"]) == 2
    assert capsys.readouterr().err == f"hwp calibrate-idm: error: {pair}: {message}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == [pair.name]
