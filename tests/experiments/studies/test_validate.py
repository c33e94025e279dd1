"""The simulated validation experiment (paper section 4): order, fairness, metrics, statistics, errors."""

from __future__ import annotations

import pytest

from controllers.profiles import DriverProfile, table2_profiles
from experiments.cli import main
from experiments.runner import load_manifest
from experiments.studies.validate import ALGORITHMS, algorithm_order, run_paths, run_validation
from hwp_env.errors import DataFormatError
from hwp_env.logs import load_episode

SHORT = {"stage_speeds_kmh": (90.0, 120.0), "offset_magnitudes_m": (0.3, 0.6), "settle_s": 5.0,
         "offset_hold_s": 1.0, "offset_pause_s": 3.0, "leaderless_s": 4.0}


def test_algorithm_order_is_a_seeded_permutation_per_driver():
    orders = {algorithm_order(0, i) for i in range(12)}
    assert all(sorted(o) == sorted(ALGORITHMS) for o in orders) and len(orders) > 1
    assert algorithm_order(3, 5) == algorithm_order(3, 5)


@pytest.fixture(scope="module")
def validation(tmp_path_factory):
    profiles = [table2_profiles()[1], table2_profiles()[0]]  # affected, unaffected
    out = tmp_path_factory.mktemp("validation")
    return out, profiles, run_validation(out, profiles, profiles, seed=4, config=SHORT, progress=False)


def test_every_driver_runs_every_algorithm_on_the_same_scenario_seed(validation):
    out, profiles, result = validation
    assert len(result.metrics) == 6 and not result.metrics["collision"].any()
    units = load_manifest(out / "manifest.json")["units"]
    for profile in profiles:
        mine = [u for u in units if u["driver_id"] == profile.driver_id]
        assert [u["algorithm"] for u in mine] == list(algorithm_order(4, profiles.index(profile)))
        assert len({u["summary"]["env_seed"] for u in mine}) == 1
        for name, path in run_paths(out, profile.driver_id).items():
            log = load_episode(path)
            assert log.metadata["algorithm"] == name and log.metadata["complete"]


def test_the_personalised_pilot_matches_each_driver_best(validation):
    _, _, result = validation
    wide = result.metrics.pivot(index="driver_id", columns="algorithm", values="lateral_error_m")
    assert (wide["P"] < wide["C1"]).all() and (wide["P"] < wide["C2"]).all()
    assert set(result.comparisons) >= {"preference_distance", "lateral_error_m"}
    comparison = result.comparisons["lateral_error_m"]
    assert comparison.means["P"] == pytest.approx(wide["P"].mean())
    for name in ("metrics.csv", "statistics.csv", "validation.md"):
        assert (result.out_dir / name).stat().st_size > 100


def test_a_rerun_resumes_without_rerunning(validation):
    out, profiles, first = validation
    again = run_validation(out, profiles, profiles, seed=4, config=SHORT, progress=False)
    assert again.run.executed == [] and len(again.run.skipped) == 6
    assert again.metrics.equals(first.metrics)


def test_a_driver_without_truth_is_an_error(tmp_path):
    profiles = [table2_profiles()[1]]
    stranger = DriverProfile("99", "unaffected", {90: 2.0}, 0.0, 0.0)
    with pytest.raises(DataFormatError, match="driver '99' has a fitted profile but no truth profile"):
        run_validation(tmp_path, [stranger], profiles, config=SHORT, progress=False)


def test_cli_reports_a_missing_profiles_file_in_one_line(tmp_path, capsys):
    code = main(["validate", "--profiles", str(tmp_path / "none.json"), "--truth", str(tmp_path / "t.json"),
                 "--out", str(tmp_path / "out")])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hwp validate: error:")


def test_truth_and_heldout_together_are_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["validate", "--profiles", str(tmp_path / "p.json"), "--truth", str(tmp_path / "t.json"),
                 "--heldout", str(tmp_path), "--out", str(out)]) == 2
    assert capsys.readouterr().err == ("hwp validate: error: --truth and --heldout are two validations with their own "
                                       "reports; choose one per command (run hwp validate twice, with a different "
                                       "--out)\n")
    assert not out.exists()
