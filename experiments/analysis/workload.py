"""Driver mental workload from heart activity (paper section 4.2): R-R intervals -> HRV.

Heart recordings (EDF, RR and ECG CSV, OpenSignals) and R peaks are in
:mod:`experiments.analysis.ecg`; :func:`load_rr_ms` / :func:`validate_rr_ms` load and
check R-R series, :func:`hrv_metrics` gives mean RR, LF,
HF and LF/HF with the paper's bands by default (4 Hz spline resampling, Welch with 64 s
Hann segments), and :func:`compare_workload` runs the across-algorithm statistics. The
pinned spectral choices and their validation: ``docs/workload-analysis.md``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd
import scipy.interpolate
import scipy.signal

from experiments.analysis.statistics import ConditionComparison, compare_conditions
from hwp_env.errors import ConfigError, DataFormatError
from hwp_env.messages import cut, echo, show_path
from hwp_env.plausibility import (
    HRV_MIN_CYCLES,
    MIN_RR_SD_MS,
    RR_INTERVAL,
    band_min_segment_s,
    check_series,
    check_unit,
    check_varies,
)

__all__ = [
    "BANDS",
    "MIN_RR_MS",
    "MAX_RR_MS",
    "HrvMetrics",
    "HrvSettings",
    "compare_workload",
    "hrv_metrics",
    "load_rr_ms",
    "validate_rr_ms",
]

#: Physiologically plausible R-R interval range [ms] (240 bpm down to 24 bpm).
MIN_RR_MS: float = 250.0
MAX_RR_MS: float = 2500.0

#: Frequency bands [Hz] as (low, high), integrated over ``low <= f < high``.
#: ``"paper"`` is section 4.2 of the paper (LF 0-0.08 Hz, HF 0.15-0.5 Hz); ``"standard"``
#: is the Task Force (1996) convention (LF 0.04-0.15 Hz, HF 0.15-0.4 Hz).
BANDS: dict[str, dict[str, tuple[float, float]]] = {
    "paper": {"lf": (0.0, 0.08), "hf": (0.15, 0.5)},
    "standard": {"lf": (0.04, 0.15), "hf": (0.15, 0.4)},
}

Interpolation = Literal["cubic", "linear"]
#: The column of R-R intervals [ms] (named in messages about their unit).
RR_COLUMN = "rr_ms"


# --------------------------------------------------------------------------------------
# R-R intervals
# --------------------------------------------------------------------------------------


def validate_rr_ms(
    rr_ms: Sequence[float] | np.ndarray,
    *,
    artefacts: Literal["raise", "remove"] = "raise",
    min_rr_ms: float = MIN_RR_MS,
    max_rr_ms: float = MAX_RR_MS,
) -> np.ndarray:
    """Check an R-R interval series and return it as a float array [ms].

    Args:
        rr_ms: R-R intervals [ms], in recording order.
        artefacts: what to do with finite, positive intervals outside
            ``[min_rr_ms, max_rr_ms]`` (missed or extra beats, movement artefacts).
            ``"raise"`` (default) raises :class:`DataFormatError`; ``"remove"`` drops
            them. Use :func:`beat_times_s` on the *raw* series to keep the time axis:
            :func:`hrv_metrics` does this, so a removed interval leaves a gap in time
            that the interpolation bridges instead of shifting later beats.
        min_rr_ms: lowest plausible interval [ms].
        max_rr_ms: highest plausible interval [ms].

    Raises:
        DataFormatError: if the series is not numbers or not 1-D, has fewer than 3
            intervals, contains NaN/inf or a non-positive value, has a median outside
            the plausible range (a wrong unit: seconds or microseconds), is constant
            (always), or has an implausible value with ``artefacts="raise"``.
    """
    if artefacts not in ("raise", "remove"):
        raise ConfigError(f"artefacts={artefacts!r} is not supported; use 'raise' or 'remove'")
    try:
        given = np.asarray(rr_ms)
    except (TypeError, ValueError) as err:  # ragged nested lists
        raise DataFormatError(f"R-R series: the R-R intervals must be numbers in ms ({cut(err)})") from None
    rr = check_series(given, where="R-R series", what="R-R intervals")
    bad = np.flatnonzero(~np.isfinite(rr))
    if bad.size:
        raise DataFormatError(
            f"R-R interval {bad[0]} is {rr[bad[0]]} ({bad.size} non-finite values); "
            "remove or repair missing values before the analysis"
        )
    bad = np.flatnonzero(rr <= 0)
    if bad.size:
        raise DataFormatError(
            f"R-R interval {bad[0]} is {rr[bad[0]]:g} ms; intervals must be positive (in ms)"
        )
    check_unit(rr, RR_INTERVAL, where="R-R series", column=RR_COLUMN)
    implausible = (rr < min_rr_ms) | (rr > max_rr_ms)
    if implausible.any() and artefacts == "raise":
        i = int(np.flatnonzero(implausible)[0])
        hint = " (are the values in seconds? pass milliseconds)" if rr[i] < 10 else ""
        raise DataFormatError(
            f"R-R interval {i} is {rr[i]:g} ms, outside the plausible "
            f"{min_rr_ms:g}-{max_rr_ms:g} ms{hint}; fix the beat detection or pass "
            "artefacts='remove'"
        )
    rr = rr[~implausible]
    if rr.size < 3:
        raise DataFormatError(f"need at least 3 valid R-R intervals, got {rr.size}")
    check_varies(rr, MIN_RR_SD_MS, where="R-R series", what="R-R intervals", unit="ms",
                 reason="a beating heart varies by tens of ms")
    return rr


def beat_times_s(rr_ms: np.ndarray) -> np.ndarray:
    """Time [s] of the R peak that ends each interval, the first peak at t = 0."""
    return np.cumsum(np.asarray(rr_ms, dtype=float)) / 1000.0


def load_rr_ms(path: str | os.PathLike[str]) -> np.ndarray:
    """Load an R-R interval series [ms] from ``.npy`` or text (one value per line).

    Text files may contain blank lines and ``#`` comments. Values are not validated
    here; :func:`hrv_metrics` validates them.

    Raises:
        DataFormatError: if the file is missing, not numeric, or not one series (a
            table of several columns is refused, never flattened).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise DataFormatError(f"R-R file {show_path(path)} does not exist; check the path")
    try:
        if path.endswith(".npy"):
            rr = np.load(path, allow_pickle=False)
        else:
            rr = np.loadtxt(path, comments="#", dtype=float, ndmin=1)
    except ValueError as err:
        raise DataFormatError(
            f"R-R file {show_path(path)}: not a numeric series in ms (one value per line): {cut(err)}"
        ) from None
    return check_series(rr, where=f"R-R file {show_path(path)}", what="R-R intervals")


# --------------------------------------------------------------------------------------
# HRV metrics
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HrvMetrics:
    """Workload metrics of one recording.

    Attributes:
        mean_rr_s: mean R-R interval [s] (the paper's RRI).
        lf_power_ms2: power in the LF band [ms^2].
        hf_power_ms2: power in the HF band [ms^2].
        lf_hf: ``lf_power_ms2 / hf_power_ms2`` [-].
        bands: the bands used, ``{"lf": (low, high), "hf": (low, high)}`` [Hz].
    """

    mean_rr_s: float
    lf_power_ms2: float
    hf_power_ms2: float
    lf_hf: float
    bands: dict[str, tuple[float, float]]


def _resolve_bands(bands: str | dict[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
    if isinstance(bands, str):
        if bands not in BANDS:
            raise ConfigError(f"bands={bands!r} is unknown; use one of {sorted(BANDS)} or a dict")
        return dict(BANDS[bands])
    if set(bands) != {"lf", "hf"}:
        raise ConfigError(f"bands must have exactly the keys 'lf' and 'hf', got {sorted(bands)}")
    out = {}
    for name, (low, high) in bands.items():
        if not 0.0 <= low < high:
            raise ConfigError(f"band {name}=({low}, {high}) Hz must satisfy 0 <= low < high")
        out[name] = (float(low), float(high))
    return out


def resampled_rr_ms(
    rr_ms: np.ndarray,
    times_s: np.ndarray,
    *,
    resample_hz: float,
    interpolation: Interpolation,
) -> np.ndarray:
    """R-R values [ms] interpolated on a uniform grid from the first to the last beat."""
    grid = np.arange(times_s[0], times_s[-1] + 1e-9, 1.0 / resample_hz)
    # interp1d(kind="cubic") is a not-a-knot cubic spline, the same as neurokit2's and
    # pyhrv's "cubic"; the grid stays inside the beats, so nothing is extrapolated.
    return scipy.interpolate.interp1d(times_s, rr_ms, kind=interpolation)(grid)


def hrv_metrics(
    rr_ms: Sequence[float] | np.ndarray,
    *,
    bands: Literal["paper", "standard"] | dict[str, tuple[float, float]] = "paper",
    resample_hz: float = 4.0,
    interpolation: Interpolation = "cubic",
    window: str = "hann",
    segment_s: float = 64.0,
    nfft: int = 4096,
    detrend: Literal["constant", "linear", "none"] = "constant",
    artefacts: Literal["raise", "remove"] = "raise",
) -> HrvMetrics:
    """Mean R-R interval and LF/HF of one recording.

    Each interval sits at the R peak that ends it; the series is interpolated onto a uniform
    ``resample_hz`` grid, its mean removed, and Welch's PSD [ms^2/Hz] taken with ``window``
    segments of ``segment_s`` (50 % overlap, per-segment ``detrend``, ``nfft`` points). Band
    power integrates the PSD over ``low <= f < high``, never the 0 Hz bin, so the paper's
    0-0.08 Hz "LF" is the power of slow oscillations (VLF plus LF in Task Force terms). Why
    each choice: ``docs/workload-analysis.md``.

    Args:
        rr_ms: R-R intervals [ms] of one recording, in order.
        bands: ``"paper"`` (LF 0-0.08 Hz, HF 0.15-0.5 Hz; default), ``"standard"``
            (LF 0.04-0.15 Hz, HF 0.15-0.4 Hz) or ``{"lf": (lo, hi), "hf": (lo, hi)}`` [Hz].
        resample_hz: resampling rate [Hz]; must exceed twice the top HF edge.
        interpolation: ``"cubic"`` spline (default) or ``"linear"``.
        window: any ``scipy.signal.get_window`` name; Hann by default.
        segment_s: Welch segment length [s]; the recording must be at least this long.
        nfft: FFT length [samples]; raised to the segment length if smaller.
        detrend: ``"constant"`` (default), ``"linear"`` or ``"none"`` (neurokit2's choice).
        artefacts: see :func:`validate_rr_ms`; mean RR also excludes removed intervals.

    Raises:
        DataFormatError: invalid R-R series or a recording shorter than ``segment_s``.
        ConfigError: invalid bands, rate, interpolation or window.
    """
    band_map = _resolve_bands(bands)
    _check_spectral_options(band_map, resample_hz, interpolation, window, segment_s, detrend)
    raw = np.asarray(rr_ms, dtype=float)
    rr = validate_rr_ms(raw, artefacts=artefacts)
    if rr.size == raw.size:
        times = beat_times_s(rr)
    else:  # keep the real time axis across removed artefacts
        keep = (raw >= MIN_RR_MS) & (raw <= MAX_RR_MS)
        times = beat_times_s(raw)[keep]
    x = resampled_rr_ms(rr, times, resample_hz=resample_hz, interpolation=interpolation)
    x = x - x.mean()
    nperseg = int(round(segment_s * resample_hz))
    if x.size < nperseg:
        raise DataFormatError(
            f"recording spans {times[-1] - times[0]:.1f} s of beats but the spectral "
            f"segment is segment_s={segment_s:g} s; record longer or pass a shorter segment_s "
            "(hwp workload --segment-s)"
        )
    freq, psd = scipy.signal.welch(x, fs=resample_hz, window=window, nperseg=nperseg, noverlap=nperseg // 2,
                                   nfft=max(nfft, nperseg), detrend=False if detrend == "none" else detrend,
                                   scaling="density")
    power = {}
    for name, (low, high) in band_map.items():
        # The 0 Hz bin is the mean heart period, not variability: never count it.
        sel = (freq >= low) & (freq < high) & (freq > 0)
        power[name] = float(np.trapezoid(psd[sel], freq[sel]))
    lf_hf = power["lf"] / power["hf"] if power["hf"] > 0 else float("inf")
    return HrvMetrics(mean_rr_s=float(rr.mean() / 1000.0), lf_power_ms2=power["lf"], hf_power_ms2=power["hf"],
                      lf_hf=float(lf_hf), bands=band_map)


def _check_spectral_options(band_map: dict[str, tuple[float, float]], resample_hz: float, interpolation: str,
                            window: str, segment_s: float, detrend: str) -> None:
    if interpolation not in ("cubic", "linear"):
        raise ConfigError(f"interpolation={interpolation!r} is not supported; use 'cubic' or 'linear'")
    top = max(high for _, high in band_map.values())
    if not resample_hz > 2 * top:
        raise ConfigError(
            f"resample_hz={resample_hz} Hz is too low for bands up to {top} Hz; "
            f"use more than {2 * top:g} Hz (4 Hz is usual)"
        )
    if not segment_s > 0:
        raise ConfigError(f"segment_s={segment_s} must be positive [s]")
    for name, band in band_map.items():
        shortest = band_min_segment_s(band)
        if segment_s < shortest:
            raise ConfigError(f"segment_s={segment_s:g} s cannot resolve the {name.upper()} band {band[0]:g}-"
                              f"{band[1]:g} Hz: a Welch segment must hold {HRV_MIN_CYCLES:g} cycles of its lowest "
                              f"frequency, so at least {shortest:.3g} s (docs/recordings.md); pass a longer "
                              "--segment-s (64 s is usual)")
    if detrend not in ("constant", "linear", "none"):
        raise ConfigError(f"detrend={detrend!r} is not supported; use 'constant', 'linear' or 'none'")
    try:
        scipy.signal.get_window(window, 8)
    except ValueError:
        raise ConfigError(f"window={window!r} is not a scipy.signal window name; try 'hann'") from None


# --------------------------------------------------------------------------------------
# Across algorithms
# --------------------------------------------------------------------------------------


def compare_workload(
    metrics: pd.DataFrame,
    *,
    metric: str,
    driver: str = "driver_id",
    algorithm: str = "algorithm",
) -> ConditionComparison:
    """Compare a workload metric (e.g. ``"mean_rr_s"`` or ``"lf_hf"``) across algorithms.

    Args:
        metrics: long table, one row per driver and algorithm, with the metric column.
        metric: column to compare.
        driver: column naming the driver (the repeated-measures subject).
        algorithm: column naming the algorithm (the condition).

    Returns:
        Means, the paper's one-way ANOVA, the repeated-measures ANOVA and Friedman with
        Holm-corrected Wilcoxon post-hoc tests; see :func:`compare_conditions`.
    """
    return compare_conditions(metrics, subject=driver, condition=algorithm, value=metric)


@dataclass(frozen=True)
class HrvSettings:
    """The spectral settings of :func:`hrv_metrics`, to run and to state next to a result.

    :meth:`columns` gives them as the columns ``hwp workload`` writes beside every
    recording's metrics, so a result never travels without its interpolation and window.
    """

    bands: str = "paper"
    resample_hz: float = 4.0
    interpolation: Interpolation = "cubic"
    window: str = "hann"
    segment_s: float = 64.0
    nfft: int = 4096
    detrend: Literal["constant", "linear", "none"] = "constant"
    artefacts: Literal["raise", "remove"] = "raise"

    def metrics(self, rr_ms: Sequence[float] | np.ndarray) -> HrvMetrics:
        """:func:`hrv_metrics` of ``rr_ms`` with these settings."""
        return hrv_metrics(rr_ms, bands=self.bands, resample_hz=self.resample_hz,  # type: ignore[arg-type]
                           interpolation=self.interpolation, window=self.window, segment_s=self.segment_s,
                           nfft=self.nfft, detrend=self.detrend, artefacts=self.artefacts)

    def columns(self) -> dict[str, object]:
        """The settings as output columns (band edges in Hz)."""
        bands = _resolve_bands(self.bands)
        return {"bands": self.bands, "lf_band_hz": "{:g}-{:g}".format(*bands["lf"]),
                "hf_band_hz": "{:g}-{:g}".format(*bands["hf"]), "interpolation": f"{self.interpolation} spline"
                if self.interpolation == "cubic" else self.interpolation, "resample_hz": self.resample_hz,
                "psd": "welch", "window": self.window, "segment_s": self.segment_s, "overlap": 0.5,
                "nfft": self.nfft, "detrend": self.detrend, "artefacts": self.artefacts}
