"""``hwp personalize`` on a small simulated manual-driving run, and its one-line errors."""

from __future__ import annotations

import json

import pytest

from controllers.profiles import load_profiles
from experiments.cli import main
from experiments.manual import run_manual_experiment
from experiments.reproduce import QUICK_CONFIGS


@pytest.fixture(scope="module")
def manual_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("manual")
    run_manual_experiment(out, "table2", 0, progress=False, scenario_configs=QUICK_CONFIGS, max_drivers=4)
    return out


def test_personalize_writes_profiles_tables_and_a_recovery_report(manual_run, tmp_path, capsys):
    out = tmp_path / "profiles.json"
    assert main(["personalize", str(manual_run), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "Personalization recovery (4 drivers" in printed
    profiles = load_profiles(out)
    assert [p.driver_id for p in profiles] == ["0", "1", "2", "3"]
    for suffix in ("-cases.csv", "-drivers.csv", ".md", "-recovery.md", "-recovery.json"):
        assert (tmp_path / f"profiles{suffix}").stat().st_size > 50, suffix
    recovery = json.loads((tmp_path / "profiles-recovery.json").read_text())
    assert recovery["n_drivers"] == 4 and recovery["method"] == "pooled"


@pytest.mark.parametrize("make_args, message", [
    (lambda run, tmp: [str(tmp / "empty"), "--out", str(tmp / "p.json")], "no"),
    (lambda run, tmp: [str(run), "--out", str(tmp / "missing" / "p.json")], "does not exist"),
    (lambda run, tmp: [str(run), "--out", str(tmp / "p.json"), "--method", "magic"], "magic"),
])
def test_bad_input_gives_one_line_and_writes_nothing(manual_run, tmp_path, capsys, make_args, message):
    (tmp_path / "empty").mkdir()
    before = sorted(p.name for p in tmp_path.iterdir())
    code = main(["personalize", *make_args(manual_run, tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("hwp personalize: error:") and message in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == before
