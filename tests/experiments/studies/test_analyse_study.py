"""hwp analyse-study on a synthetic 3-participant study folder with known workload."""

from __future__ import annotations

import shutil

import pandas as pd
import pytest

from experiments.cli import main
from experiments.studies.synthetic_study import PAPER_EFFECTS, TRUTH_FILE, synthesise_study


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    # two participants with drives (manual, held-out, rides), the third with recordings only
    return synthesise_study(tmp_path_factory.mktemp("study") / "study", 3, seed=3, ride_duration_s=200.0, drives=2)


@pytest.fixture(scope="module")
def results(study, tmp_path_factory):
    out = tmp_path_factory.mktemp("results") / "out"
    assert main(["analyse-study", str(study), "--out", str(out)]) == 0
    return out


def test_layout_of_the_synthetic_study(study):
    for participant in ("p01", "p02"):
        for pilot in PAPER_EFFECTS:
            assert (study / participant / "rides" / pilot / "drive.parquet").is_file()
        assert (study / participant / "heldout" / "following.gaze.parquet").is_file()
    assert sorted(p.name for p in (study / "p01" / "rides" / "P").iterdir()) == ["drive.parquet", "ecg.edf"]
    assert sorted(p.name for p in (study / "p02" / "rides" / "C2").iterdir()) == ["drive.parquet", "rr.csv"]
    assert sorted(p.name for p in (study / "p03" / "rides" / "C2").iterdir()) == ["ecg.edf"]
    assert not (study / "p03" / "heldout").exists()


def test_workload_recovers_the_generating_values(study, results):
    workload = pd.read_csv(results / "workload.csv")
    truth = pd.read_csv(study / TRUTH_FILE)
    both = workload.merge(truth, on=["participant", "pilot"], suffixes=("", "_true"))
    assert len(both) == 9
    assert set(both["kind"]) == {"edf", "rr-csv"}
    # every beat found; the R peaks of the EDF ECG sit on 4 ms samples, the RR CSV holds 0.1 ms
    assert (both["n_intervals"] == both["n_intervals_true"]).all()
    assert (both["mean_rri_s"] - both["mean_rri_s_true"]).abs().max() < 0.0001
    # LF/HF of two sines over white noise; cubic resampling and Welch leakage cost a few %
    assert ((both["lf_hf"] / both["lf_hf_true"]) - 1).abs().max() < 0.10
    assert set(workload["interpolation"]) == {"cubic spline"} and set(workload["window"]) == {"hann"}


def test_statistics_and_table3(results):
    stats = pd.read_csv(results / "statistics.csv")
    lf_hf = stats[stats["measure"] == "lf_hf"].set_index("test")
    means = stats[(stats["measure"] == "lf_hf") & stats["test"].str.startswith("mean")].set_index("a")["statistic"]
    assert means["P"] < means["C1"] < means["C2"]
    assert lf_hf.loc["repeated-measures ANOVA", "df"] == "2, 4"
    assert lf_hf.loc["repeated-measures ANOVA", "p"] < 0.05
    # 3 participants all ordered alike: the smallest Friedman p with n = 3, k = 3 is exp(-3)
    assert lf_hf.loc["Friedman", "p"] == pytest.approx(0.049787, abs=1e-6)
    posthoc = stats[stats["test"] == "Wilcoxon signed-rank (post hoc)"]
    assert len(posthoc) == 9 and (posthoc["p_holm"] >= posthoc["p"]).all()
    table3 = pd.read_csv(results / "table3.csv")
    assert set(table3["item"].astype(str)) == {"1", "2", "3", "4", "5", "all"}
    assert (table3["n_drivers"] == 3).all()
    assert (results / "fig11.png").stat().st_size > 10_000 and (results / "fig12.png").stat().st_size > 10_000


def test_heldout_scores_where_present(results):
    heldout = pd.read_csv(results / "heldout.csv")
    assert sorted(set(heldout["participant"])) == ["p01", "p02"] and len(heldout) == 6
    assert (heldout["following_samples"] > 0).all()
    stats = pd.read_csv(results / "heldout-statistics.csv")
    assert set(stats["b"]) == {"C1", "C2"} and (stats["n"] == 2).all()
    assert "p03: no heldout/ drive or no ride logs; no held-out scores" in (results / "study.md").read_text()


def test_layout_errors(study, tmp_path, capsys):
    broken = tmp_path / "study"
    shutil.copytree(study, broken, ignore=shutil.ignore_patterns("*.parquet"))
    (broken / "p02" / "rides" / "C1" / "extra.csv").write_text("rr_ms\n800\n")
    assert main(["analyse-study", str(broken), "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err == (f"hwp analyse-study: error: {broken / 'p02' / 'rides' / 'C1'}: a ride folder "
                                       "holds exactly one heart recording (.edf/.bdf/.csv/.txt/.npy), found extra.csv, "
                                       "rr.csv\n")


def _with_session(folder, complete: bool, steps: int = 3) -> None:
    import json

    (folder / "session.json").write_text(json.dumps({"schema": "hwp.study/1", "complete": complete, "steps": {
        f"s{k}": {"state": "done"} for k in range(steps)}}))


def test_an_incomplete_session_is_left_out_with_a_note(study, tmp_path, capsys):
    """Issue 27: a participant whose hwp study session is incomplete was analysed as if complete."""
    copy = tmp_path / "study"
    shutil.copytree(study, copy)
    for name in ("p01", "p02"):
        _with_session(copy / name, complete=True)
    _with_session(copy / "p03", complete=False, steps=12)
    out = tmp_path / "out"
    assert main(["analyse-study", str(copy), "--out", str(out)]) == 0
    assert sorted(pd.read_csv(out / "workload.csv")["participant"].unique()) == ["p01", "p02"]
    assert ("- p03: left out: its hwp study session is not complete (12 steps done); finish it with the same "
            "hwp study command") in (out / "study.md").read_text()
    assert capsys.readouterr().out.startswith("hwp analyse-study: 2 participants;")
    _with_session(copy / "p02", complete=False, steps=0)
    (copy / "p01" / "session.json").write_text("{not json")
    assert main(["analyse-study", str(copy), "--out", str(tmp_path / "out2")]) == 2
    assert capsys.readouterr().err == (
        f"hwp analyse-study: error: {copy} holds 0 participant folder(s) to analyse (p01: left out: "
        f"{copy / 'p01' / 'session.json'} is unreadable; finish it with the same hwp study command; p02: left out: its "
        "hwp study session is not complete (0 steps done); finish it with the same hwp study command; p03: left out: "
        "its hwp study session is not complete (12 steps done); finish it with the same hwp study command); the "
        "statistics across pilots need at least 2 (layout: docs/recordings.md)\n")
    assert not (tmp_path / "out2").exists()


def test_a_replaced_recording_is_not_analysed(study, tmp_path):
    from experiments.studies.analyse_study import analyse_study

    copy = tmp_path / "study"
    shutil.copytree(study, copy, ignore=shutil.ignore_patterns("*.parquet"))
    (copy / "p02" / "rides" / "C1" / "rr.replaced-20270101T000000Z.csv").write_text("rr_ms\n0.9\n0.9\n0.9\n")
    assert len(analyse_study(copy).workload) == 9
