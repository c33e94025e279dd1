"""LF/HF of ``hwp workload`` against neurokit2 on the pyhrv sample (the table in docs/recordings.md).

Run: ``python docs/examples/workload_vs_neurokit2.py PYHRV_FOLDER`` (the folder with
``SampleNNISeriesShort.npy``, ``SampleNNISeriesLong.npy`` and ``SampleECG.txt``; the
first and the last are in ``tests/data/pyhrv``). It writes the R-R series as RR-interval
CSVs and the ECG as a raw-ECG CSV into a temporary folder, runs ``hwp workload`` on them
and compares with neurokit2 configured as closely as it allows.
"""

from __future__ import annotations

import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from experiments.analysis.ecg import detect_r_peaks, read_opensignals_ecg
from experiments.analysis.workload import BANDS, hrv_metrics
from experiments.cli import main

warnings.simplefilter("ignore")
import neurokit2 as nk


def _nk_hrv_frequency(rr: np.ndarray, bands: str) -> float:
    """neurokit2's hrv_frequency with our bands and 4 Hz (its own interpolation and Welch window)."""
    lf, hf = BANDS[bands]["lf"], BANDS[bands]["hf"]
    times = np.cumsum(rr) / 1000.0
    out = nk.hrv_frequency({"RRI": rr, "RRI_Time": times}, interpolation_rate=4, lf=lf, hf=hf,
                           vhf=(max(hf[1], 0.5), 0.6), normalize=False)
    return float(out["HRV_LFHF"].iloc[0])


def _nk_same_settings(rr: np.ndarray, bands: str, segment_s: float) -> float:
    """neurokit2's two steps of hrv_frequency with our settings (cubic, 4 Hz, Hann, segment, bins from 0 Hz)."""
    lf, hf = BANDS[bands]["lf"], BANDS[bands]["hf"]
    times = np.cumsum(rr) / 1000.0
    x, _, _ = nk.intervals_process(rr, intervals_time=times, interpolate=True, interpolation_rate=4, method="cubic")
    power = nk.signal_power(x, frequency_band=[lf, hf], sampling_rate=4, method="welch", normalize=False,
                            window=segment_s, window_type="hann", min_frequency=0).to_numpy()[0]
    return float(power[0] / power[1])


def measure(folder: Path) -> pd.DataFrame:
    tmp = Path(tempfile.mkdtemp())
    series = {name: np.load(folder / f"SampleNNISeries{name}.npy").astype(float) for name in ("Short", "Long")}
    ecg = read_opensignals_ecg(folder / "SampleECG.txt")
    series["ECG"] = np.diff(detect_r_peaks(ecg.signal, ecg.sampling_rate_hz)).astype(float)
    for name in ("Short", "Long"):
        (tmp / f"{name}.csv").write_text("rr_ms\n" + "\n".join(f"{v:g}" for v in series[name]) + "\n")
    (tmp / "ECG.csv").write_text("ecg\n" + "\n".join(f"{v:g}" for v in ecg.signal) + "\n")
    rows = []
    for bands in ("paper", "standard"):
        for name in ("Short", "Long", "ECG"):
            segment = 10.0 if name == "ECG" else 64.0
            args = ["workload", str(tmp / f"{name}.csv"), "--bands", bands, "--segment-s", f"{segment:g}",
                    "--out", str(tmp / "out.csv")]
            code = main(args + (["--sampling-rate-hz", "1000"] if name == "ECG" else []))
            rr = series[name]
            if name == "ECG":  # a 10 s segment cannot resolve LF (2 cycles of 0.04 Hz: 50 s): refused
                assert code == 2
                rows.append({"recording": name, "n_intervals": rr.size, "bands": bands, "segment_s": segment,
                             "hwp_workload": "refused", "nk_hrv_frequency": _nk_hrv_frequency(rr, bands),
                             "hwp_nk_mode": "refused", "nk_same_settings": _nk_same_settings(rr, bands, segment)})
                continue
            assert code == 0
            ours = pd.read_csv(tmp / "out.csv").iloc[0]
            nk_mode = hrv_metrics(rr, bands=bands, segment_s=segment, nfft=int(2 * segment * 4),
                                  detrend="none").lf_hf
            rows.append({"recording": name, "n_intervals": int(ours["n_intervals"]), "bands": bands,
                         "segment_s": segment, "hwp_workload": ours["lf_hf"],
                         "nk_hrv_frequency": _nk_hrv_frequency(rr, bands),
                         "hwp_nk_mode": nk_mode, "nk_same_settings": _nk_same_settings(rr, bands, segment)})
    return pd.DataFrame(rows)


if __name__ == "__main__":
    table = measure(Path(sys.argv[1]))
    print("| " + " | ".join(table.columns) + " |\n|" + "---|" * len(table.columns))
    for row in table.itertuples(index=False):
        print("| " + " | ".join(f"{v:.4f}" if isinstance(v, float) else str(v) for v in row) + " |")
