"""Every command with ``--out``, driven into outputs it cannot write: one line, exit 2, nothing created.

Three kinds of bad output for each command: a folder that cannot be written to (immutable
with ``chattr +i`` as root, read-only by mode otherwise), a parent that is a file, and the
wrong kind at the path itself (a folder where a file is expected, a file where a folder is).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from controllers.profiles import save_profiles, table2_profiles
from experiments.analysis.workload import load_rr_ms
from experiments.cli import main
from experiments.data.import_drive import export_drive_csv
from experiments.data.import_gaze import export_gaze_csv
from experiments.data.synthetic_highd import synthesise_recording
from experiments.studies.synthetic_study import synthesise_study
from experiments.studies.manual import run_manual_experiment
from experiments.studies.reproduce import QUICK_CONFIGS
from hwp_env.logs import GAZE_SCHEMA, load_episode, load_table

DATA = Path(__file__).resolve().parents[2] / "data" / "fhwa"
PYHRV = Path(__file__).resolve().parents[2] / "data" / "pyhrv"


def _lock(folder: Path) -> bool:
    """Make ``folder`` unwritable for this process; False if this machine cannot."""
    if os.geteuid() == 0:
        return shutil.which("chattr") is not None and \
            subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode == 0
    folder.chmod(0o555)
    return True


def _unlock(folder: Path) -> None:
    if os.geteuid() == 0:
        subprocess.run(["chattr", "-i", str(folder)], capture_output=True)
    else:
        folder.chmod(0o755)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("inputs")
    profiles = root / "profiles.json"
    save_profiles(table2_profiles()[:2], profiles)
    logs = root / "manual"
    run_manual_experiment(logs, "table2", 0, progress=False, scenario_configs=QUICK_CONFIGS, max_drivers=2)
    synthesise_recording(root / "highd", "01", n_vehicles=60, seed=1)
    sweep = root / "sweep.toml"
    sweep.write_text("population = 'table2'\ndrivers = 1\n[grid.scenario]\nlane_width_m = [3.75]\n")
    rr = root / "rr.csv"
    rr.write_text("rr_ms\n" + "\n".join(f"{v:g}" for v in load_rr_ms(PYHRV / "SampleNNISeriesShort.npy")) + "\n")
    answers = root / "answers.csv"
    answers.write_text("driver_id,algorithm,item,grade\n1,P,1,5\n")
    drive = logs / "logs" / "driver-0" / "following.parquet"
    export_drive_csv(load_episode(drive), root / "drive.csv")
    export_gaze_csv(load_table(drive.with_name("following.gaze.parquet"), GAZE_SCHEMA), root / "gaze.csv")
    study = synthesise_study(root / "study", 2, ride_duration_s=100.0, drives=0)
    return {"profiles": profiles, "logs": logs, "truth": logs / "truth.json", "highd": root / "highd",
            "pair": DATA / "run-20-veh-30-pair-2030.csv", "sweep": sweep, "rr": rr, "answers": answers,
            "drive_csv": root / "drive.csv", "gaze_csv": root / "gaze.csv", "drive": drive, "study": study}


#: command -> (its arguments before --out, whether --out names a file).
COMMANDS = {
    "render": (lambda i: ["render"], True),
    "personalize": (lambda i: ["personalize", str(i["logs"])], True),
    "calibrate-idm": (lambda i: ["calibrate-idm", str(i["pair"])], True),
    "manual": (lambda i: ["manual", "--population", "random:2"], False),
    "validate": (lambda i: ["validate", "--profiles", str(i["truth"]), "--truth", str(i["truth"])], False),
    "reproduce": (lambda i: ["reproduce", "--quick"], False),
    "sweep": (lambda i: ["sweep", str(i["sweep"])], False),
    "highd": (lambda i: ["highd", str(i["highd"])], False),
    "export-highd": (lambda i: ["export-highd", str(i["logs"])], False),
    "train": (lambda i: ["train", "--timesteps", "64"], False),
    "compare": (lambda i: ["compare", "--drivers", "1", "--episodes", "1"], False),
    "drive": (lambda i: ["drive", "--virtual-participant", "1", "--headless", "--duration-s", "1"], False),
    "workload": (lambda i: ["workload", str(i["rr"])], True),
    "questionnaire": (lambda i: ["questionnaire", str(i["answers"])], True),
    "import-drive": (lambda i: ["import-drive", str(i["drive_csv"])], True),
    "import-gaze": (lambda i: ["import-gaze", str(i["gaze_csv"]), "--drive", str(i["drive"])], True),
    "analyse-study": (lambda i: ["analyse-study", str(i["study"])], False),
    "study": (lambda i: ["study", "--participant", "v1", "--virtual-participant", "1", "--short"], False),
}


def _run(argv: list[str], capsys) -> tuple[int, list[str]]:
    code = main(argv)
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err + captured.out
    return code, captured.err.strip().splitlines()


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_bad_outputs_get_one_line_and_leave_nothing(command, inputs, tmp_path, capsys):
    make_args, is_file = COMMANDS[command]
    name = "out.gif" if command == "render" else "out.json" if is_file else "out"
    args = make_args(inputs)

    locked = tmp_path / "locked"
    locked.mkdir()
    if not _lock(locked):
        pytest.skip("cannot make a folder unwritable here (root without chattr)")
    try:
        code, err = _run([*args, "--out", str(locked / name)], capsys)
        assert code == 2 and len(err) == 1 and err[0].startswith(f"hwp {command}: error: cannot "), err
        assert "permission denied" in err[0] and list(locked.iterdir()) == []
    finally:
        _unlock(locked)

    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    code, err = _run([*args, "--out", str(a_file / name)], capsys)
    assert code == 2 and len(err) == 1, err
    assert err[0] == f"hwp {command}: error: cannot {'write' if is_file else 'create'} {a_file / name}: " \
                     f"{a_file} is a file, not a folder; choose another path"

    wrong = tmp_path / name  # the output's own name, as the other kind
    if is_file:
        wrong.mkdir()
        expected = f"hwp {command}: error: cannot write {wrong}: it is a folder; give a file name"
    else:
        wrong.write_text("x")
        expected = f"hwp {command}: error: cannot create {wrong}: it is a file, not a folder; choose another path"
    code, err = _run([*args, "--out", str(wrong)], capsys)
    assert code == 2 and err == [expected]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["a-file", "locked", name])
