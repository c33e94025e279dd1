"""hwp validate / compare --heldout refuse logs the profiles were fitted on and another population (issue 27, 2)."""

from __future__ import annotations

import json

import pytest

from experiments.cli import main
from experiments.studies.manual import run_manual_experiment
from experiments.studies.reproduce import QUICK_CONFIGS


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("provenance")
    run_manual_experiment(root / "M", "table2", 0, progress=False, scenario_configs=QUICK_CONFIGS, max_drivers=2,
                          sessions=2)
    run_manual_experiment(root / "R", "random:2", 1, progress=False, scenario_configs=QUICK_CONFIGS, max_drivers=2,
                          sessions=2)
    assert main(["personalize", str(root / "M" / "session-a"), "--out", str(root / "A.json")]) == 0
    assert main(["personalize", str(root / "R" / "session-a"), "--out", str(root / "other.json")]) == 0
    return root


def _files(folder):
    return {p: p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("command", ["validate", "compare"])
def test_the_fitted_session_and_another_population_are_refused_before_any_run(study, command, tmp_path, capsys):
    capsys.readouterr()
    before = _files(study)
    extra = ["--drivers", "0"] if command == "compare" else []
    session_a = study / "M" / "session-a"
    assert main([command, "--profiles", str(study / "A.json"), "--heldout", str(session_a), *extra,
                 "--out", str(tmp_path / "out")]) == 2
    log = session_a / "logs" / "driver-0" / "following.parquet"
    assert capsys.readouterr().err == (
        f"hwp {command}: error: held-out log {log} is one {study / 'A.json'} was fitted on (same SHA-256 as "
        f"logs/driver-0/following.parquet in {session_a.resolve()}); pass another session's folder (e.g. session-b)\n")
    assert main([command, "--profiles", str(study / "other.json"), "--heldout", str(study / "M" / "session-b"),
                 *extra, "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err == (
        f"hwp {command}: error: {study / 'other.json'} was fitted on another population (the true preferences in "
        f"{(study / 'R' / 'session-a').resolve()}/truth.json differ from {study / 'M' / 'session-b' / 'truth.json'}); "
        "pass the profiles fitted on these drivers' other session\n")
    assert not (tmp_path / "out").exists() and _files(study) == before


def test_old_profiles_are_run_with_a_one_line_warning(study, tmp_path, capsys):
    document = json.loads((study / "A.json").read_text())
    del document["provenance"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(document))
    capsys.readouterr()
    assert main(["validate", "--profiles", str(old), "--heldout", str(study / "M" / "session-b"), "--no-floor",
                 "--out", str(tmp_path / "v"), "--no-progress"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0] == (f"hwp validate: warning: {old} records no provenance (written by an older hwp or by hand): "
                      f"cannot check that {study / 'M' / 'session-b'} was held out from the fit; refit with hwp "
                      "personalize to have it checked")
    assert (tmp_path / "v" / "heldout-manifest.json").is_file()
