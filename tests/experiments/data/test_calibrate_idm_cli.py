"""``hwp calibrate-idm`` on the test copies of the FHWA pairs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd
import pytest

from controllers.profiles import load_profiles
from experiments.data import calibrate_idm
from hwp_env.io import OutputError
from hwp_env.errors import ConfigError, DataFormatError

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
    ns = _parse(["calibrate-idm", *map(str, PAIRS), "--out", str(out), "--workers", "2", "--validate"])
    assert ns.func(ns) == 0
    profiles = {p.driver_id: p for p in load_profiles(out)}
    assert set(profiles) == {"run-20-veh-30", "run-19-veh-78"}
    driver = profiles["run-20-veh-30"]
    assert driver.style == "unaffected" and driver.alpha == 0.0 and driver.tau_s == 0.0
    idm = driver.extra["idm"]
    assert 1.0 <= idm["accel_exponent"] <= 8.0 and 0.0 < idm["rmspe"] < 0.2
    assert 0.0 <= idm["reaction_time_s"] <= 2.0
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
