"""Faults and bad input: nothing is lost, duplicated or half-written.

* a real ``hwp sweep`` process SIGKILLed at seeded random moments, again and again, and
  restarted until it finishes, gives the bytes of an uninterrupted run;
* a unit that raises: the other units finish, the run exits non-zero naming the unit, and
  a rerun redoes only that unit;
* a second run into a folder in use refuses (the lock);
* a table of malformed inputs across the commands: one line on stderr, a non-zero exit,
  no traceback and no new file.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from controllers.profiles import save_profiles, table2_profiles
from experiments.studies import sweep
from experiments.cli import main
from experiments.runner.core import LOCK_FILE, load_manifest

DATA = Path(__file__).resolve().parents[2] / "data" / "fhwa"

#: 2 grid points x 2 drivers x 4 pilots = 16 short episodes (about 0.3 s each).
CONFIG = """
population = "random:2"
seed = 1
algorithms = ["P", "C1", "following"]
metrics = ["preference_distance", "lateral_error_m", "collision"]
[scenario]
stage_speeds_kmh = [100.0]
offset_magnitudes_m = [0.3, 0.5]
settle_s = 3.0
offset_hold_s = 1.0
offset_pause_s = 3.0
leaderless_s = 2.0
[grid.scenario]
lane_width_m = [3.5, 3.75]
[grid.pilot]
alpha = [0.5, 1.0]
"""
N_UNITS = 16
FAILING = "1/s0001/C1/1"


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.endswith(".timing.json")}  # wall times (docs/runner.md)


def _hwp(*args: str) -> list[str]:
    return [sys.executable, "-m", "experiments.cli", *args]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The config file and an uninterrupted serial run of it."""
    folder = tmp_path_factory.mktemp("faults")
    config = folder / "sweep.toml"
    config.write_text(CONFIG)
    assert main(["sweep", str(config), "--out", str(folder / "reference"), "--no-progress"]) == 0
    return config, folder / "reference"


def _complete(out) -> int:
    """Units the run's journal records as complete (0 before it exists)."""
    if not (out / "manifest.json").exists():
        return 0
    try:
        return [e["status"] for e in load_manifest(out / "manifest.json")["units"]].count("complete")
    except Exception:  # caught mid-write by the poll: count it at the next one
        return 0


def test_repeated_sigkill_and_restart_give_the_bytes_of_an_uninterrupted_run(reference, tmp_path):
    config, clean = reference
    out = tmp_path / "killed"
    rng = np.random.default_rng(7)
    partial_kills = 0
    for attempt in range(5):
        workers = str(1 + attempt % 2)  # serial and two worker processes (which must die with the run)
        # One episode per unit of work, so that kills land between units as well as inside them.
        process = subprocess.Popen(_hwp("sweep", str(config), "--out", str(out), "--workers", workers,
                                        "--chunk-size", "1", "--no-progress"), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        # A random moment of the run proper, after this attempt completed a unit (however slow
        # the machine): during a unit, between units, while a manifest or a log is written.
        done_before = _complete(out)
        deadline = time.monotonic() + 120
        while _complete(out) <= done_before and process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(float(rng.uniform(0.0, 0.5)))
        if process.poll() is not None:
            break  # finished before the kill
        process.send_signal(signal.SIGKILL)
        assert process.wait(timeout=30) == -signal.SIGKILL
        if (out / "manifest.json").exists():  # read through the journal, which holds the latest state
            statuses = [e["status"] for e in load_manifest(out / "manifest.json")["units"]]
            partial_kills += 0 < statuses.count("complete") < N_UNITS
    assert partial_kills >= 2, partial_kills  # the kills did land in the middle of the work
    finished = subprocess.run(_hwp("sweep", str(config), "--out", str(out), "--workers", "2", "--no-progress"),
                              capture_output=True, text=True, timeout=120)
    assert finished.returncode == 0, finished.stderr
    manifest = load_manifest(out / "manifest.json")
    keys = [e["key"] for e in manifest["units"]]
    assert len(keys) == len(set(keys)) == N_UNITS and all(e["status"] == "complete" for e in manifest["units"])
    assert _snapshot(out) == _snapshot(clean)  # no stray temporary file, lock or duplicate either


def test_a_unit_that_raises_fails_alone_and_a_rerun_retries_only_it(reference, tmp_path, monkeypatch, capsys):
    config, clean = reference
    out = tmp_path / "failing"
    real = sweep.execute_sweep_units

    def flaky(units, out_dir, **kwargs):
        if any(unit.key == FAILING for unit in units):
            raise RuntimeError("injected fault")
        return real(units, out_dir, **kwargs)

    monkeypatch.setattr(sweep, "execute_sweep_units", flaky)
    assert main(["sweep", str(config), "--out", str(out), "--no-progress", "--chunk-size", "1"]) == 1
    captured = capsys.readouterr()
    assert f"hwp sweep: unit {FAILING} failed: RuntimeError: injected fault (test_faults.py:" in captured.err
    assert f"{N_UNITS} units: {N_UNITS} run now (1 failed)" in captured.out
    assert "Traceback" not in captured.err and not (out / "sweep.csv").exists()
    statuses = {e["key"]: e["status"] for e in load_manifest(out / "manifest.json")["units"]}
    assert statuses.pop(FAILING) == "failed" and set(statuses.values()) == {"complete"}

    monkeypatch.setattr(sweep, "execute_sweep_units", real)
    assert main(["sweep", str(config), "--out", str(out), "--no-progress"]) == 0
    assert f"{N_UNITS} units: 1 run now (0 failed), {N_UNITS - 1} already complete" in capsys.readouterr().out
    assert _snapshot(out) == _snapshot(clean)


def test_a_second_run_into_a_folder_in_use_refuses(reference, tmp_path, capsys):
    config, clean = reference
    out = tmp_path / "busy"
    first = subprocess.Popen(_hwp("sweep", str(config), "--out", str(out), "--no-progress"),
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        lock = out / LOCK_FILE
        deadline = time.monotonic() + 60
        while not (lock.exists() and lock.read_text().strip()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert first.poll() is None, "the first run ended before the second started"
        assert main(["sweep", str(config), "--out", str(out), "--no-progress"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"hwp sweep: error: {out} is in use by another hwp run (pid {first.pid}); "
                       "wait for it or choose another --out"]
    finally:
        _, stderr = first.communicate(timeout=120)
    assert first.returncode == 0, stderr
    assert _snapshot(out) == _snapshot(clean)  # the refused run wrote nothing into it


# -- malformed inputs ----------------------------------------------------------------------
def _inputs(root: Path) -> dict[str, Path]:
    """Bad input files of every kind, under ``root``."""
    root.mkdir()
    good = root / "profiles.json"
    save_profiles(table2_profiles()[:2], good)
    document = json.loads(good.read_text())
    files = {"good": good}
    files["schema"] = root / "schema.json"
    files["schema"].write_text(json.dumps({**document, "schema": "hwp.profiles/9"}))
    nan = json.loads(good.read_text())
    nan["drivers"][1]["alpha"] = float("nan")
    files["nan"] = root / "nan.json"
    files["nan"].write_text(json.dumps(nan))
    files["truncated_json"] = root / "truncated.json"
    files["truncated_json"].write_text(good.read_text()[:40])
    files["one_driver"] = root / "one.json"
    save_profiles(table2_profiles()[:1], files["one_driver"])
    files["empty_dir"] = root / "empty"
    files["empty_dir"].mkdir()
    logs = root / "logs" / "driver-0"
    logs.mkdir(parents=True)
    (logs / "following.parquet").write_bytes(b"PAR1" + bytes(range(200)))  # a truncated Parquet file
    files["logs"] = root / "logs"
    files["csv_nan"] = root / "run-1-veh-2-pair-3.csv"
    lines = (DATA / "run-20-veh-30-pair-2030.csv").read_text().splitlines()
    header, row = lines[0], lines[1].split(",")
    row[1] = "nan"
    files["csv_nan"].write_text("\n".join([header, ",".join(row), *lines[2:]]) + "\n")
    files["csv_good"] = root / "run-20-veh-30-pair-2030.csv"
    files["csv_good"].write_text((DATA / "run-20-veh-30-pair-2030.csv").read_text())
    files["csv_columns"] = root / "run-1-veh-2-pair-4.csv"
    files["csv_columns"].write_text("a,b\n1,2\n")
    toml = {
        "bad_toml": "population = \n",
        "unknown_key": "populaton = 'table2'\n",
        "schema_toml": "schema = 'hwp.sweep/2'\n",
        "grid_key": "[grid.scenario]\nlane_width = [3.5]\n",
        "range": "[grid.scenario]\nlane_width_m = [9.0]\n",
        "nan_toml": "[scenario]\nlane_width_m = nan\n",
        "empty_list": "[grid.scenario]\nlane_width_m = []\n",
        "alpha": "algorithms = ['following']\n[pilot]\nalpha = 2.0\n",
        "population": "population = 'random:0'\n",
        "empty_toml": "# nothing\n",
    }
    for name, text in toml.items():
        files[name] = root / f"{name}.toml"
        files[name].write_text(text)
    return files


#: (command line with {placeholders} from _inputs and {out}, a fragment of the message).
MALFORMED = [
    ("manual --population random:x --out {out}", "unknown population 'random:x'"),
    ("manual --population random:2 --workers 0 --out {out}", "--workers 0 is invalid"),
    ("manual --population random:2 --ray-address 1.2.3.4:6379 --out {out}", "needs --backend ray"),
    ("validate --profiles {root}/missing.json --truth {good} --out {out}", "profile file not found"),
    ("validate --profiles {schema} --truth {good} --out {out}", "hwp.profiles/9"),
    ("validate --profiles {nan} --truth {good} --out {out}", "alpha"),
    ("validate --profiles {truncated_json} --truth {good} --out {out}", "truncated.json"),
    ("validate --profiles {good} --truth {one_driver} --out {out}", "has a fitted profile but no truth profile"),
    ("validate --profiles {good} --truth {good} --seed -1 --out {out}", "argument --seed: -1 must be >= 0"),
    ("reproduce --population table3 --out {out}", "unknown population 'table3'"),
    ("reproduce --seed -2 --out {out}", "argument --seed: -2 must be >= 0"),
    ("calibrate-idm {root}/none.csv --out {root}/idm.json", "no such file"),
    ("calibrate-idm {empty_dir} --out {root}/idm.json", "directory holds no *.csv file"),
    ("calibrate-idm {csv_nan} --out {root}/idm.json", "run-1-veh-2-pair-3.csv"),
    ("calibrate-idm {csv_columns} --out {root}/idm.json", "run-1-veh-2-pair-4.csv"),
    ("calibrate-idm {csv_good} --out {good}/idm.json", "profiles.json is a file, not a folder"),
    ("sweep {empty_toml} --out {out}", "the sweep config is empty"),
    ("calibrate-idm {csv_nan} --workers 0 --out {root}/idm.json", "--workers 0 is invalid"),
    ("sweep {root}/missing.toml --out {out}", "sweep config not found"),
    ("sweep {bad_toml} --out {out}", "not valid TOML"),
    ("sweep {unknown_key} --out {out}", "did you mean 'population'"),
    ("sweep {schema_toml} --out {out}", "is not supported"),
    ("sweep {grid_key} --out {out}", "did you mean 'lane_width_m'"),
    ("sweep {range} --out {out}", "lane_width_m = 9.0 is out of range"),
    ("sweep {nan_toml} --out {out}", "lane_width_m = nan must be finite"),
    ("sweep {empty_list} --out {out}", "must be a non-empty list"),
    ("sweep {alpha} --out {out}", "alpha = 2.0 is out of range"),
    ("sweep {population} --out {out}", "out of range"),
    ("sweep {good} --out {out}", "not valid TOML"),
    ("personalize {empty_dir} --out {root}/p.json", "no following"),
    ("personalize {logs} --out {root}/p.json", "following.parquet"),
    ("personalize {root}/nowhere --out {root}/p.json", "does not exist"),
]


@pytest.mark.parametrize("argv, fragment", MALFORMED, ids=[f"{a.split()[0]}-{i}" for i, (a, _) in enumerate(MALFORMED)])
def test_malformed_input_gives_one_line_and_no_output(argv, fragment, tmp_path, capsys):
    files = _inputs(tmp_path / "in")
    out = tmp_path / "out"
    before = _snapshot(tmp_path)
    paths = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*"))
    args = argv.format(out=out, root=tmp_path / "in", **files).split()
    code = main(args)
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert code != 0
    assert len(err) == 1 and err[0].startswith(f"hwp {args[0]}: error: "), captured.err
    assert fragment in err[0] and "Traceback" not in captured.err + captured.out
    assert not out.exists() and _snapshot(tmp_path) == before
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == paths  # no new folder


def test_the_malformed_table_covers_every_runner_command():
    commands = {argv.split()[0] for argv, _ in MALFORMED}
    assert len(MALFORMED) >= 20 and {"manual", "validate", "reproduce", "calibrate-idm", "sweep"} <= commands
