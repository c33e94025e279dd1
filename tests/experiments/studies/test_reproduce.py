"""The main job end to end (--quick): outputs, the honesty of the report, and resuming."""

from __future__ import annotations

import json
import re
import shutil

import pandas as pd
import pytest

from controllers.profiles import load_profiles
from personalization.discovery import find_driver_logs
from personalization.provenance import HeldoutError, check_heldout, fitted_provenance, read_provenance
from experiments.studies.reproduce import QUICK_DRIVERS, ReproduceArgs, reproduce

FIGURES = ("fig4_10_gaze.png", "fig5_cases.png", "fig6_affected.png", "fig9_clustering.png",
           "preference_distance.png", "heldout_response_mismatch.png")
TABLES = ("personalization-cases.csv", "personalization-drivers.csv", "recovery.md", "metrics.csv",
          "statistics.csv", "aoi-anova.csv", "heldout-metrics.csv", "heldout-statistics.csv")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "results"
    reproduce(ReproduceArgs(out=str(out), quick=True, workers=2, progress=False))
    return out


def test_quick_run_writes_report_profiles_truth_tables_and_figures(quick_run):
    out = quick_run
    report = (out / "report.md").read_text()
    assert "Everything in this report is simulated" in report and "No measure here is a workload measure" in report
    assert "# Part I. By construction" in report and "# Part II. Held-out (eq5 drivers)" in report
    assert "P has the lowest mean distance to the Eq. 5 truth" in report and "personalization helps" in report
    assert "**Noise: `literature`** (HDM perception errors and lane wander at literature sizes" in report
    assert "Recovery against the truth: Eq. 5 drivers: styles " in report and "T_p MAE " in report
    assert {p.extra["truth"]["noise"] for p in load_profiles(out / "truth.json")} == {"literature"}
    assert len(load_profiles(out / "profiles.json")) == QUICK_DRIVERS
    assert len(load_profiles(out / "truth.json")) == QUICK_DRIVERS
    # The profiles record what they were fitted on (hwp personalize's block): session A, held out from B.
    provenance = read_provenance(out / "profiles.json")
    assert provenance == fitted_provenance(find_driver_logs(out / "manual" / "session-a"), out / "manual" / "session-a")
    assert check_heldout(out / "profiles.json", out / "manual" / "session-b") is None
    with pytest.raises(HeldoutError, match="is one .* was fitted on"):
        check_heldout(out / "profiles.json", out / "manual" / "session-a")
    for name in FIGURES:
        assert (out / "figures" / name).stat().st_size > 10_000, name
    for name in TABLES:
        assert (out / "tables" / name).stat().st_size > 50, name
    metrics = pd.read_csv(out / "tables" / "metrics.csv")
    assert len(metrics) == 3 * QUICK_DRIVERS and set(metrics["algorithm"]) == {"P", "C1", "C2"}
    assert not metrics["collision"].any()
    heldout = pd.read_csv(out / "tables" / "heldout-metrics.csv")
    assert set(heldout["driver_id"].astype(str)) == {p.driver_id for p in load_profiles(out / "profiles.json")}
    assert {"P", "population-average", "shuffled-lateral", "shuffled-headway", "lane-centring", "oracle",
            "human-replicate"} <= set(heldout["pilot"])


def test_an_interrupted_run_resumes_to_the_same_results(quick_run, tmp_path):
    resumed = tmp_path / "results"
    shutil.copytree(quick_run, resumed)
    # A run killed in the validation stage: one log gone, the report and a figure never written.
    (resumed / "validation" / "runs" / "driver-3" / "C1.parquet").unlink()
    (resumed / "report.md").unlink()
    (resumed / "figures" / "fig9_clustering.png").unlink()
    reproduce(ReproduceArgs(out=str(resumed), quick=True, workers=1, progress=False))
    # profiles.json: the same profiles; its provenance names the folder the logs are in now (a copy here).
    assert load_profiles(resumed / "profiles.json") == load_profiles(quick_run / "profiles.json")
    moved = (resumed / "profiles.json").read_text().replace(str(resumed.resolve()), str(quick_run.resolve()))
    assert moved == (quick_run / "profiles.json").read_text()
    for name in ("truth.json", "tables/metrics.csv", "tables/statistics.csv",
                 "tables/recovery.md", "validation/runs/driver-3/C1.parquet", "validation/manifest.json"):
        assert (resumed / name).read_bytes() == (quick_run / name).read_bytes(), name
    assert (resumed / "report.md").exists() and (resumed / "figures" / "fig9_clustering.png").exists()
    # Issue 27: the report of a resumed run states the original run's time and the resumed one's.
    first = json.loads((quick_run / "timing.json").read_text())["runs"][0]["elapsed_s"]
    assert re.search(rf"Run: --quick .*, \d+ s in 2 runs \(first {first:.0f} s, resumed \d+ s\)\.",
                     (resumed / "report.md").read_text())
