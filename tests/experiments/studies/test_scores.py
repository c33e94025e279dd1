"""hwp workload and hwp questionnaire on the pyhrv sample (tests/data/pyhrv/) and hand-made answers."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from experiments.analysis.ecg import (
    load_heart_recording,
    read_opensignals_ecg,
    rr_from_ecg,
)
from experiments.analysis.workload import hrv_metrics, load_rr_ms
from experiments.cli import main
from hwp_env.errors import ConfigError, DataFormatError

DATA = Path(__file__).resolve().parents[2] / "data" / "pyhrv"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("heart")
    rr = load_rr_ms(DATA / "SampleNNISeriesShort.npy")
    (root / "rr.csv").write_text("timestamp,rr_ms\n" + "".join(f"{i},{v:g}\n" for i, v in enumerate(rr)))
    ecg = read_opensignals_ecg(DATA / "SampleECG.txt")
    (root / "ecg.csv").write_text("ecg\n" + "\n".join(f"{v:g}" for v in ecg.signal) + "\n")
    import pyedflib

    edf = pyedflib.EdfWriter(str(root / "ecg.edf"), 2, file_type=pyedflib.FILETYPE_EDFPLUS)
    edf.setSignalHeaders([{"label": label, "dimension": "uV", "sample_frequency": 1000, "physical_max": 1100.0,
                           "physical_min": 0.0, "digital_max": 32767, "digital_min": -32768, "transducer": "",
                           "prefilter": ""} for label in ("Resp", "ECG II")])
    signal = np.concatenate([ecg.signal, np.full(-ecg.signal.size % 1000, ecg.signal[-1])])
    edf.writeSamples([np.zeros_like(signal), signal])
    edf.close()
    return {"rr": rr, "ecg": ecg, **{k: root / f for k, f in (("rr_csv", "rr.csv"), ("ecg_csv", "ecg.csv"),
                                                               ("edf", "ecg.edf"))}}


def test_workload_on_rr_csv_states_its_settings(files, tmp_path, capsys):
    for bands in ("paper", "standard"):
        out = tmp_path / f"{bands}.csv"
        assert main(["workload", str(files["rr_csv"]), "--bands", bands, "--out", str(out)]) == 0
        row = pd.read_csv(out).iloc[0]
        assert row["lf_hf"] == pytest.approx(hrv_metrics(files["rr"], bands=bands).lf_hf, rel=1e-5)
        assert (row["kind"], row["n_intervals"], row["interpolation"], row["window"], row["segment_s"]) == \
            ("rr-csv", 337, "cubic spline", "hann", 64)
    assert row["lf_band_hz"] == "0.04-0.15" and row["lf_hf"] == pytest.approx(0.3709, abs=5e-4)
    assert "LF/HF 0.371" in capsys.readouterr().out


def test_raw_ecg_from_csv_edf_and_opensignals_give_the_same_intervals(files):
    reference = rr_from_ecg(files["ecg"])
    assert reference.size == 28
    from_csv = load_heart_recording(files["ecg_csv"], sampling_rate_hz=1000.0)
    from_edf = load_heart_recording(files["edf"])
    assert from_csv.kind == "ecg-csv" and from_edf.kind == "edf" and from_edf.sampling_rate_hz == 1000.0
    assert np.array_equal(from_csv.rr_ms, reference)
    assert np.abs(from_edf.rr_ms - reference).max() <= 2.0  # EDF stores 16-bit samples
    assert load_heart_recording(DATA / "SampleECG.txt").kind == "opensignals"


def test_raw_ecg_needs_its_rate_and_a_long_enough_segment(files, tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"is a raw-ECG CSV \(column 'ecg'\); pass its rate with --sampling-rate-hz"):
        load_heart_recording(files["ecg_csv"])
    code = main(["workload", str(files["ecg_csv"]), "--sampling-rate-hz", "1000", "--out", str(tmp_path / "w.csv")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "spans 20.9 s of beats but the spectral segment is segment_s=64 s" in err[0]
    # a 16 s segment cannot resolve the paper's LF band (2 cycles of 0.04 Hz need 50 s): refused, nothing written
    assert main(["workload", str(files["ecg_csv"]), "--sampling-rate-hz", "1000", "--segment-s", "16",
                 "--out", str(tmp_path / "w.csv")]) == 2
    assert capsys.readouterr().err == ("hwp workload: error: segment_s=16 s cannot resolve the LF band 0-0.08 Hz: a "
                                       "Welch segment must hold 2 cycles of its lowest frequency, so at least 50 s "
                                       "(docs/recordings.md); pass a longer --segment-s (64 s is usual)\n")
    assert not (tmp_path / "w.csv").exists()
    long_csv = tmp_path / "ecg-long.csv"  # the 20.9 s sample three times: 62.7 s
    long_csv.write_text("ecg\n" + "\n".join(f"{v:g}" for v in np.tile(files["ecg"].signal, 3)) + "\n")
    assert main(["workload", str(long_csv), "--sampling-rate-hz", "1000", "--segment-s", "50", "--artefacts",
                 "remove", "--out", str(tmp_path / "w.csv")]) == 0
    assert pd.read_csv(tmp_path / "w.csv")["r_peak_detector"].iloc[0].startswith("neurokit2")


def test_recording_errors_name_file_column_and_row(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("rr_ms\n800\n810\nx\n")
    with pytest.raises(DataFormatError, match=rf"^{bad}: column 'rr_ms', row 4: 'x' is not a number$"):
        load_heart_recording(bad)
    bad.write_text("rr_ms\n800\n-5\n")
    with pytest.raises(DataFormatError, match=r"column 'rr_ms', row 3: -5 ms is not a positive interval"):
        load_heart_recording(bad)
    bad.write_text("hr_bpm\n60\n")
    with pytest.raises(DataFormatError, match=r"no column 'rr_ms' \(R-R intervals\) or 'ecg' \(raw ECG\)"):
        load_heart_recording(bad)


def test_questionnaire_command_gives_table3_means(tmp_path, capsys):
    answers = tmp_path / "answers.csv"
    rows = ["driver_id,algorithm,item_1,item_2,item_3,item_4,item_5",
            "1,P,5,4,5,4,5", "1,C1,3,3,4,3,3", "2,P,4,4,4,5,4", "2,C1,2,3,3,4,3"]
    answers.write_text("\n".join(rows) + "\n")
    out = tmp_path / "table3.csv"
    assert main(["questionnaire", str(answers), "--out", str(out)]) == 0
    table = pd.read_csv(out)
    overall = table[table["item"] == "all"].set_index("algorithm")["mean_grade"]
    assert overall.to_dict() == {"P": 4.4, "C1": 3.1}
    item4 = table[(table["item"] == "4") & (table["algorithm"] == "C1")].iloc[0]
    assert (item4["mean_grade"], item4["n_answers"]) == (3.5, 2)
    assert "mean score P 4.40, C1 3.10 (2 drivers)" in capsys.readouterr().out
    answers.write_text("\n".join([*rows, "2,C1,2,3,3,9,3"]) + "\n")
    kept = out.read_bytes()
    assert main(["questionnaire", str(answers), "--out", str(out), "--force"]) == 2
    assert capsys.readouterr().err == f"hwp questionnaire: error: {answers}: column 'item_4', row 6: 9 is invalid; " \
        "use an integer 1-5\n"
    assert out.read_bytes() == kept  # a refused rerun leaves the old table


# -- issue 27: R-R series that used to become numbers -----------------------------------------------------------


def _rr_file(tmp_path: Path, name: str, values) -> Path:
    path = tmp_path / name
    if name.endswith(".npy"):
        np.save(path, np.asarray(values))
    else:
        path.write_text(values)
    return path


@pytest.mark.parametrize(("name", "values", "message"), [
    pytest.param("table.npy", np.tile(load_rr_ms(DATA / "SampleNNISeriesShort.npy")[:300], (2, 1)).T,
                 "R-R file {path}: the R-R intervals must be one series (1-D), got shape 300x2; pass one column",
                 id="2-d-array"),
    pytest.param("words.npy", np.array(["800", "810", "790"]),
                 "R-R file {path}: the R-R intervals are not numbers (found str96 values); give one number per "
                 "value", id="strings"),
    pytest.param("flat.txt", "800\n" * 400,
                 "{path}: R-R series: the R-R intervals are constant (standard deviation 0 ms, below 1 ms: a beating "
                 "heart varies by tens of ms); pass the recorded series", id="constant"),
    pytest.param("seconds.csv", "rr_ms\n" + "".join(f"{v / 1000:g}\n" for v in
                                                    load_rr_ms(DATA / "SampleNNISeriesShort.npy")),
                 "{path}: column 'rr_ms': the median 0.867 ms is outside the plausible 250 to 2500 ms; the column "
                 "looks like s: multiply it by 1000 to get ms", id="seconds"),
    pytest.param("two-columns.txt", "800 810\n790 805\n",
                 "R-R file {path}: the R-R intervals must be one series (1-D), got shape 2x2; pass one column",
                 id="2-column-text"),
])
def test_bad_rr_series_are_refused_and_nothing_written(tmp_path, capsys, name, values, message):
    path = _rr_file(tmp_path, name, values)
    out = tmp_path / "w.csv"
    assert main(["workload", str(path), "--out", str(out)]) == 2
    assert capsys.readouterr().err == f"hwp workload: error: {message.format(path=path)}\n"
    assert not out.exists()


def test_segment_too_short_for_the_bands_is_refused(files, tmp_path, capsys):
    for segment, band, edge, shortest in (("1", "LF", "0-0.08", "50"), ("49.9", "LF", "0-0.08", "50")):
        assert main(["workload", str(files["rr_csv"]), "--segment-s", segment, "--out", str(tmp_path / "w.csv")]) == 2
        assert capsys.readouterr().err == (
            f"hwp workload: error: segment_s={segment} s cannot resolve the {band} band {edge} Hz: a Welch segment "
            f"must hold 2 cycles of its lowest frequency, so at least {shortest} s (docs/recordings.md); pass a "
            "longer --segment-s (64 s is usual)\n")
    assert not (tmp_path / "w.csv").exists()
    assert main(["workload", str(files["rr_csv"]), "--segment-s", "50", "--out", str(tmp_path / "w.csv")]) == 0
    with pytest.raises(ConfigError, match=r"^segment_s=13 s cannot resolve the HF band 0.15-0.5 Hz: .* at least "
                                          r"13.3 s"):
        hrv_metrics(files["rr"], bands={"lf": (0.2, 0.3), "hf": (0.15, 0.5)}, segment_s=13.0)


def test_non_utf8_recording_name_is_printed_escaped(files, tmp_path, capsys):
    path = Path(os.fsdecode(bytes(tmp_path) + b"/r\xffr.csv"))
    path.write_bytes(files["rr_csv"].read_bytes())
    assert main(["workload", str(path), "--out", str(tmp_path / "w.csv")]) == 0
    assert capsys.readouterr().out.startswith("hwp workload: r\\xffr.csv: mean RRI ")
    assert pd.read_csv(tmp_path / "w.csv")["recording"].iloc[0].endswith("r\\xffr.csv")


def test_pyedflib_prints_nothing_on_a_broken_edf(files, tmp_path, capfd):
    broken = tmp_path / "cut.edf"
    broken.write_bytes(files["edf"].read_bytes()[:20000])
    assert main(["workload", str(broken), "--out", str(tmp_path / "w.csv")]) == 2
    captured = capfd.readouterr()
    assert captured.out == ""
    assert captured.err.startswith(f"hwp workload: error: {broken}: not a readable EDF/EDF+ file (") and \
        captured.err.count("\n") == 1


def test_one_driver_and_one_recording_are_counted_in_the_singular(files, tmp_path, capsys):
    answers = tmp_path / "answers.csv"
    answers.write_text("driver_id,algorithm,item_1,item_2,item_3,item_4,item_5\n1,P,5,4,5,4,5\n1,C1,3,3,4,3,3\n")
    assert main(["questionnaire", str(answers), "--out", str(tmp_path / "t.csv")]) == 0
    assert capsys.readouterr().out == f"hwp questionnaire: mean score P 4.60, C1 3.20 (1 driver); written to " \
                                      f"{tmp_path / 't.csv'}\n"
    assert main(["workload", str(files["rr_csv"]), "--out", str(tmp_path / "w.csv")]) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith("hwp workload: 1 recording, paper bands")
