"""Tests of experiments.analysis.workload on the real pyhrv recordings in tests/data/pyhrv/.

neurokit2 (a runtime dependency: it finds the R peaks) is also the reference of the
spectral cross-checks.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.signal

from experiments.analysis.ecg import EcgRecording, detect_r_peaks, read_opensignals_ecg, rr_from_ecg
from experiments.analysis.workload import (
    BANDS,
    compare_workload,
    hrv_metrics,
    load_rr_ms,
    validate_rr_ms,
)
from hwp_env.errors import ConfigError, DataFormatError

DATA = Path(__file__).resolve().parents[2] / "data" / "pyhrv"
RR_SHORT = DATA / "SampleNNISeriesShort.npy"
ECG = DATA / "SampleECG.txt"

# Measured (see docs/workload-analysis.md): with identical settings the largest relative
# difference to neurokit2 is 1.3e-6 (standard bands) and 7.1e-5 (paper LF band, which
# reaches down to the first non-zero bin where the two band edges differ slightly);
# 5e-4 leaves room for other library versions.
SAME_SETTINGS_RTOL = 5e-4
# neurokit2's hrv_frequency as shipped (quadratic interpolation, 150 s segments, no
# per-segment detrend) differs from our pinned defaults by 9.2 % on this sample.
AS_SHIPPED_RTOL = 0.15


@pytest.fixture(scope="module")
def nk():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import neurokit2

    return neurokit2


@pytest.fixture(scope="module")
def rr() -> np.ndarray:
    return load_rr_ms(RR_SHORT)


@pytest.fixture(scope="module")
def ecg() -> EcgRecording:
    return read_opensignals_ecg(ECG)


# -- R-R intervals --------------------------------------------------------------------


def test_load_short_sample(rr):
    assert rr.shape == (337,)
    assert rr.mean() == pytest.approx(888.96, abs=0.01)


def test_load_text_series(tmp_path):
    path = tmp_path / "rr.txt"
    path.write_text("# RR [ms]\n800\n810\n\n790\n")
    assert load_rr_ms(path).tolist() == [800.0, 810.0, 790.0]


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ([800, np.nan, 790, 800], r"R-R interval 1 is nan"),
        ([800, -5, 790, 800], r"R-R interval 1 is -5 ms; intervals must be positive"),
        ([800, 810, 3000, 800], r"R-R interval 2 is 3000 ms, outside the plausible 250-2500 ms"),
        ([0.8, 0.81, 0.79, 0.8], r"^R-R series: column 'rr_ms': the median 0.8 ms is outside the plausible 250 to "
                                 r"2500 ms; the column looks like s: multiply it by 1000 to get ms$"),
        ([8e5, 8.1e5, 7.9e5], r"the median 800000 ms .*; the column looks like us: divide it by 1000 to get ms$"),
        ([800, 810], r"at least 3 valid R-R intervals"),
        ([[800, 810]], r"^R-R series: the R-R intervals must be one series \(1-D\), got shape 1x2; pass one column$"),
        (["800", "810", "790"], r"^R-R series: the R-R intervals are not numbers \(found str96 values\)"),
        ([800.0] * 100, r"^R-R series: the R-R intervals are constant \(standard deviation 0 ms, below 1 ms: a "
                        r"beating heart varies by tens of ms\); pass the recorded series$"),
    ],
)
def test_validate_rr_errors(values, match):
    with pytest.raises(DataFormatError, match=match):
        validate_rr_ms(values)


def test_load_errors(tmp_path):
    with pytest.raises(DataFormatError, match="does not exist"):
        load_rr_ms(tmp_path / "missing.npy")
    bad = tmp_path / "bad.txt"
    bad.write_text("800\nabc\n")
    with pytest.raises(DataFormatError, match="not a numeric series in ms"):
        load_rr_ms(bad)


def test_artefact_removal_keeps_time_axis(rr):
    # A missed beat merges two intervals into one of about 2 x 889 ms, which is plausible;
    # a spurious 3000 ms gap is not. Removing it must not shift the beats after it.
    corrupted = rr.copy()
    corrupted[100] = 3000.0
    with pytest.raises(DataFormatError, match="artefacts='remove'"):
        hrv_metrics(corrupted)
    clean = hrv_metrics(rr, bands="standard")
    fixed = hrv_metrics(corrupted, bands="standard", artefacts="remove")
    assert fixed.mean_rr_s == pytest.approx(np.delete(rr, 100).mean() / 1000)
    assert fixed.lf_hf == pytest.approx(clean.lf_hf, rel=0.15)
    assert validate_rr_ms(corrupted, artefacts="remove").size == rr.size - 1


# -- spectral metrics -----------------------------------------------------------------


def _beats_with_modulation(amp_lf_ms, amp_hf_ms, duration_s=600.0, mean_rr_ms=800.0):
    """R-R intervals of a heart whose period is sinusoidally modulated at 0.1 and 0.25 Hz."""
    t, rr = 0.0, []
    while t < duration_s:
        value = (
            mean_rr_ms
            + amp_lf_ms * np.sin(2 * np.pi * 0.1 * t)
            + amp_hf_ms * np.sin(2 * np.pi * 0.25 * t)
        )
        t += value / 1000.0
        rr.append(value)  # sampled at the beat that ends the interval, as hrv_metrics assumes
    return np.array(rr)


@pytest.mark.parametrize("interpolation", ["cubic", "linear"])
def test_band_powers_of_known_sinusoids(interpolation):
    # A sinusoid of amplitude A [ms] has power A^2 / 2 [ms^2]: 40 ms -> 800, 20 ms -> 200.
    rr = _beats_with_modulation(40.0, 20.0)
    m = hrv_metrics(rr, bands="standard", interpolation=interpolation)
    expected_lf, expected_hf = 40.0**2 / 2, 20.0**2 / 2
    if interpolation == "linear":
        # Linear interpolation between beats T = 0.8 s apart is a triangle kernel with
        # amplitude response sinc^2(f T), so power is scaled by sinc^4(f T).
        expected_lf *= np.sinc(0.1 * 0.8) ** 4
        expected_hf *= np.sinc(0.25 * 0.8) ** 4
    assert m.lf_power_ms2 == pytest.approx(expected_lf, rel=0.01)
    assert m.hf_power_ms2 == pytest.approx(expected_hf, rel=0.02)
    assert m.lf_hf == pytest.approx(expected_lf / expected_hf, rel=0.03)
    assert m.mean_rr_s == pytest.approx(0.8, abs=0.002)
    # 0.1 Hz is outside the paper's LF band (0-0.08 Hz): almost nothing is left there.
    assert hrv_metrics(rr, bands="paper", interpolation=interpolation).lf_power_ms2 < 0.02 * 800


def test_paper_lf_band_excludes_dc_and_ten_seconds_rhythm():
    # 0.05 Hz lies in both LF bands; 0.1 Hz only in the standard one. The mean (800 ms)
    # must not leak into the paper's LF band that starts at 0 Hz.
    t, rr = 0.0, []
    while t < 600.0:
        value = 800.0 + 30.0 * np.sin(2 * np.pi * 0.05 * t) + 20.0 * np.sin(2 * np.pi * 0.25 * t)
        t += value / 1000.0
        rr.append(value)
    m = hrv_metrics(np.array(rr), bands="paper")
    assert m.lf_power_ms2 == pytest.approx(30.0**2 / 2, rel=0.03)
    assert m.hf_power_ms2 == pytest.approx(20.0**2 / 2, rel=0.03)
    assert m.lf_hf == pytest.approx(450.0 / 200.0, rel=0.05)
    assert m.bands == BANDS["paper"]


@pytest.mark.parametrize(("interpolation", "expected"), [("cubic", 0.37), ("linear", 0.47)])
def test_short_sample_reproduces_published_reference(rr, interpolation, expected):
    # Reference values of the pyhrv sample (README in tests/data/pyhrv/).
    m = hrv_metrics(rr, bands="standard", interpolation=interpolation)
    assert m.lf_hf == pytest.approx(expected, abs=0.005)
    assert m.mean_rr_s == pytest.approx(0.88896, abs=1e-5)


@pytest.mark.parametrize("interpolation", ["cubic", "linear"])
@pytest.mark.parametrize("bands", ["standard", "paper"])
def test_lf_hf_matches_neurokit2_with_same_settings(nk, rr, bands, interpolation):
    # neurokit2's own pipeline (the two steps hrv_frequency runs), configured like ours:
    # same beat times, 4 Hz, same interpolation, 64 s Hann segments, 512-point FFT, no
    # per-segment detrend (neurokit2 cannot detrend per segment) and bins from 0 Hz.
    times = np.cumsum(rr) / 1000.0
    lf, hf = BANDS[bands]["lf"], BANDS[bands]["hf"]
    x, _, _ = nk.intervals_process(
        rr, intervals_time=times, interpolate=True, interpolation_rate=4, method=interpolation
    )
    ref = nk.signal_power(
        x, frequency_band=[lf, hf], sampling_rate=4, method="welch", normalize=False,
        window=64, window_type="hann", min_frequency=0,
    ).to_numpy()[0]
    ours = hrv_metrics(
        rr, bands=bands, interpolation=interpolation, segment_s=64, nfft=512, detrend="none"
    )
    assert ours.lf_power_ms2 == pytest.approx(ref[0], rel=SAME_SETTINGS_RTOL)
    assert ours.hf_power_ms2 == pytest.approx(ref[1], rel=SAME_SETTINGS_RTOL)
    assert ours.lf_hf == pytest.approx(ref[0] / ref[1], rel=SAME_SETTINGS_RTOL)


def test_lf_hf_close_to_neurokit2_hrv_frequency_as_shipped(nk, rr):
    times = np.cumsum(rr) / 1000.0
    ref = nk.hrv_frequency(
        {"RRI": rr, "RRI_Time": times}, interpolation_rate=4, lf=(0.04, 0.15), hf=(0.15, 0.4)
    )["HRV_LFHF"].iloc[0]
    ours = hrv_metrics(rr, bands="standard").lf_hf
    assert ours == pytest.approx(ref, rel=AS_SHIPPED_RTOL)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"bands": "tasks"}, r"bands='tasks' is unknown"),
        ({"bands": {"lf": (0.2, 0.1), "hf": (0.15, 0.4)}}, r"0 <= low < high"),
        ({"interpolation": "quadratic"}, r"use 'cubic' or 'linear'"),
        ({"resample_hz": 0.8}, r"too low for bands up to 0.5 Hz"),
        ({"window": "nonsense"}, r"not a scipy.signal window name"),
        ({"detrend": "mean"}, r"detrend='mean' is not supported"),
    ],
)
def test_hrv_metrics_config_errors(rr, kwargs, match):
    with pytest.raises(ConfigError, match=match):
        hrv_metrics(rr, **kwargs)


def test_hrv_metrics_rejects_too_short_recording(rr):
    with pytest.raises(DataFormatError, match="pass a shorter segment_s"):
        hrv_metrics(rr[:40])


# -- raw ECG --------------------------------------------------------------------------


def test_read_opensignals(ecg):
    assert ecg.sampling_rate_hz == 1000.0
    assert ecg.label == "A2"
    assert ecg.signal.shape == (22350,)


def test_read_opensignals_errors(tmp_path):
    no_header = tmp_path / "plain.txt"
    no_header.write_text("1\t2\t3\n")
    with pytest.raises(DataFormatError, match="no OpenSignals header with a 'sampling rate'"):
        read_opensignals_ecg(no_header)
    broken = tmp_path / "broken.txt"
    broken.write_text('# OpenSignals Text File Format\n# {"dev": {"sampling rate": 1000}\n')
    with pytest.raises(DataFormatError, match="JSON header is invalid"):
        read_opensignals_ecg(broken)
    with pytest.raises(DataFormatError, match="does not exist"):
        read_opensignals_ecg(tmp_path / "missing.txt")


@pytest.fixture(scope="module")
def reference_beats(nk, ecg) -> np.ndarray:
    """neurokit2's R peaks, checked for physiological sanity before use as reference."""
    fs = ecg.sampling_rate_hz
    cleaned = nk.ecg_clean(ecg.signal, sampling_rate=fs)
    _, info = nk.ecg_peaks(cleaned, sampling_rate=fs)
    ref = np.asarray(info["ECG_R_Peaks"])
    rr_s = np.diff(ref) / fs
    # Plausible, regular rhythm: no missed beat (would double an interval) and no extra
    # beat (would halve one); the first and last beats are within one R-R of the edges,
    # so no beat at either end is missing.
    assert 0.6 < rr_s.min() and rr_s.max() < 1.0
    assert rr_s.max() / np.median(rr_s) < 1.3 and rr_s.min() / np.median(rr_s) > 0.7
    assert ref[0] / fs < rr_s.min() and (ecg.signal.size - ref[-1]) / fs < rr_s.min()
    # Every reference beat is the apex of the raw ECG (linear baseline removed) within
    # +-150 ms. The motion artefact at 19-20 s was also checked by eye on a plot.
    for peak in ref:
        start = max(0, peak - 150)
        window = scipy.signal.detrend(ecg.signal[start : peak + 150])
        assert abs(int(np.argmax(window)) - (peak - start)) <= 10
    return ref


def test_r_peaks_find_every_beat_of_sample(ecg, reference_beats):
    peaks = detect_r_peaks(ecg.signal, ecg.sampling_rate_hz)
    assert peaks.size == reference_beats.size == 29
    # one-to-one: nearest reference beat within 50 ms, no reference beat used twice
    nearest = np.abs(peaks[:, None] - reference_beats[None, :]).argmin(axis=1)
    assert np.unique(nearest).size == peaks.size
    assert np.abs(peaks - reference_beats[nearest]).max() <= 50  # samples at 1 kHz = ms


def test_r_peaks_inverted_lead(ecg, reference_beats):
    peaks = detect_r_peaks(-ecg.signal, ecg.sampling_rate_hz)
    assert peaks.size == reference_beats.size
    assert np.abs(peaks - reference_beats).max() <= 50


def test_rr_from_ecg(ecg, reference_beats):
    rr = rr_from_ecg(ecg)
    assert rr.size == 28
    assert rr == pytest.approx(np.diff(reference_beats), abs=10)
    assert validate_rr_ms(rr).size == 28


def test_ecg_errors(ecg):
    with pytest.raises(ConfigError, match="sampling_rate_hz is required"):
        rr_from_ecg(ecg.signal)
    with pytest.raises(ConfigError, match="too low for R-peak detection"):
        detect_r_peaks(ecg.signal, 50)
    bad = ecg.signal.copy()
    bad[10] = np.nan
    with pytest.raises(DataFormatError, match="NaN or inf samples"):
        detect_r_peaks(bad, 1000)
    with pytest.raises(DataFormatError, match="only 0 R peaks found"):
        rr_from_ecg(np.zeros(5000), 1000)


# -- across algorithms ----------------------------------------------------------------


def test_compare_workload_on_metric_table():
    rng = np.random.default_rng(3)
    rows = [
        {"driver_id": f"d{i}", "algorithm": alg, "lf_hf": base + shift + rng.normal(0, 0.05)}
        for i, base in enumerate(rng.uniform(0.3, 1.0, 16))
        for alg, shift in (("P", 0.0), ("C1", 0.3), ("C2", 0.5))
    ]
    res = compare_workload(pd.DataFrame(rows), metric="lf_hf")
    assert list(res.means) == ["P", "C1", "C2"]
    assert res.means["P"] < res.means["C1"] < res.means["C2"]
    assert res.repeated.p < 1e-6 and res.repeated.p < res.one_way.p
    assert res.friedman is not None and all(t.p_holm < 0.01 for t in res.friedman.posthoc)
