"""A synthetic study folder for ``hwp analyse-study``: heart recordings, answers and drives.

:func:`synthesise_study` writes the documented layout (``docs/recordings.md``) for N virtual
participants. Each ride's heart recording is an R-R series with a known mean and LF/HF
(:func:`synthetic_rr_ms`: a 0.05 Hz and a 0.25 Hz oscillation plus white noise), saved as
an RR-interval CSV or as a single-lead ECG in EDF (:func:`write_synthetic_ecg_edf`: a QRS
spike at each beat); the pilots' effect on RRI and LF/HF and the questionnaire means follow
the paper's section 4 (:data:`PAPER_EFFECTS`). With ``drives``, the participants are the
first Table 2 drivers: their manual drives (``hwp manual``, two sessions: personalize on the
first, the second is held out), and P/C1/C2 rides on the held-out realisation.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from experiments.analysis.questionnaire import ITEMS
from hwp_env.io import atomic_write_text, ensure_folder
from controllers.profiles import load_profiles
from experiments.studies.comparators import comparator_specs
from experiments.studies.manual import run_manual_experiment
from experiments.studies.personalize import PersonalizeArgs, run as run_personalize
from experiments.episodes import drive_logged
from hwp_env.logs import load_episode

__all__ = ["PAPER_EFFECTS", "STUDY_CONFIGS", "TRUTH_FILE", "synthesise_study", "synthetic_rr_ms",
           "write_synthetic_ecg_edf"]

#: Pilot -> (mean RRI [s], LF/HF, mean questionnaire grade), the paper's means (section 4).
PAPER_EFFECTS: dict[str, tuple[float, float, float]] = {"P": (0.914, 0.415, 4.25), "C1": (0.906, 0.919, 3.33),
                                                        "C2": (0.898, 1.157, 3.08)}
#: Short scenarios of the synthetic drives (one 100 km/h stage with 3 cases, 43 s).
STUDY_CONFIGS: dict[str, dict[str, Any]] = {
    "free": {"duration_s": 5.0},
    "following": {"stage_speeds_kmh": (100.0,), "offset_magnitudes_m": (0.3, 0.5, 0.6), "settle_s": 5.0,
                  "offset_hold_s": 1.0, "offset_pause_s": 3.0},
}
LF_HZ, HF_HZ = 0.05, 0.25
#: The generating mean RRI and LF/HF of every ride (a file beside the participant folders).
TRUTH_FILE = "truth.csv"


def synthetic_rr_ms(mean_rr_s: float, lf_hf: float, duration_s: float, rng: np.random.Generator, *,
                    hf_amplitude_ms: float = 25.0, noise_ms: float = 3.0) -> np.ndarray:
    """R-R intervals [ms]: ``mean + a_lf sin(2 pi 0.05 t) + a_hf sin(2 pi 0.25 t) + noise``.

    ``a_lf = a_hf sqrt(lf_hf)``, so the two oscillations' powers (``a^2 / 2``) have the ratio
    ``lf_hf``; both lie in the paper's and in the standard LF and HF bands.
    """
    phase = rng.uniform(0, 2 * np.pi, size=2)
    a_lf = hf_amplitude_ms * np.sqrt(lf_hf)
    t, rr = 0.0, []
    while t < duration_s:
        value = (1000.0 * mean_rr_s + a_lf * np.sin(2 * np.pi * LF_HZ * t + phase[0])
                 + hf_amplitude_ms * np.sin(2 * np.pi * HF_HZ * t + phase[1]) + noise_ms * rng.standard_normal())
        rr.append(value)
        t += value / 1000.0
    return np.asarray(rr)


def write_synthetic_ecg_edf(rr_ms: np.ndarray, path: str | os.PathLike[str], *, sampling_rate_hz: int = 250,
                            rng: np.random.Generator | None = None) -> np.ndarray:
    """A single-lead ECG in EDF+ (signal ``ECG``, mV) with a beat at the end of each interval.

    The first beat is at 0.5 s, the last 0.3-0.5 s before the end (0.2 s data records);
    each beat is a 12 ms Gaussian R wave (1 mV) with a small S wave and a T wave, over
    0.02 mV white noise. A longer flat lead-in or tail draws false beats from neurokit2's
    filters, a shorter one loses the edge beat (``docs/recordings.md``).

    Returns:
        The R-R intervals [ms] in the file (``rr_ms``).
    """
    import pyedflib

    rng = rng or np.random.default_rng(0)
    beats = 0.5 + np.concatenate([[0.0], np.cumsum(rr_ms) / 1000.0])
    record_s = 0.2
    n = round(np.ceil((beats[-1] + 0.3) / record_s) * record_s * sampling_rate_hz)
    t = np.arange(n) / sampling_rate_hz
    ecg = 0.02 * rng.standard_normal(n)
    for b in beats:
        near = slice(max(0, int((b - 0.4) * sampling_rate_hz)), min(n, int((b + 0.5) * sampling_rate_hz)))
        dt = t[near] - b
        ecg[near] += np.exp(-0.5 * (dt / 0.012) ** 2) - 0.25 * np.exp(-0.5 * ((dt - 0.03) / 0.01) ** 2) \
            + 0.3 * np.exp(-0.5 * ((dt - 0.25) / 0.04) ** 2)
    path = Path(path)
    ensure_folder(path.parent)
    writer = pyedflib.EdfWriter(str(path), 1, file_type=pyedflib.FILETYPE_EDFPLUS)
    try:
        writer.setSignalHeaders([{"label": "ECG", "dimension": "mV", "sample_frequency": sampling_rate_hz,
                                  "physical_max": 5.0, "physical_min": -5.0, "digital_max": 32767,
                                  "digital_min": -32768, "transducer": "synthetic", "prefilter": ""}])
        with warnings.catch_warnings():  # "forcing a record duration": the rate stays whole
            warnings.simplefilter("ignore")
            writer.setDatarecordDuration(record_s)
        writer.writeSamples([ecg])
    finally:
        writer.close()
    return np.asarray(rr_ms, dtype=float)


def _answers(participant: str, rng: np.random.Generator) -> str:
    rows = []
    for pilot, (_, _, mean_grade) in PAPER_EFFECTS.items():
        grades = np.clip(np.rint(mean_grade + 0.6 * rng.standard_normal(len(ITEMS))), 1, 5).astype(int)
        rows.append({"driver_id": participant, "algorithm": pilot, **{f"item_{i}": g for i, g in zip(ITEMS, grades)}})
    return pd.DataFrame(rows).to_csv(index=False)


def _drives(out: Path, participants: list[str], seed: int) -> None:
    """Manual drives (session a), the held-out drive (session b) and the P/C1/C2 rides on it."""

    with tempfile.TemporaryDirectory(dir=out, prefix=".synthetic-") as tmp:
        manual = Path(tmp) / "manual"
        run_manual_experiment(manual, "table2", seed, sessions=2, progress=False, scenario_configs=STUDY_CONFIGS,
                              max_drivers=len(participants))
        run_personalize(PersonalizeArgs(str(manual / "session-a"), str(Path(tmp) / "profiles.json"), permutations=99))
        specs = comparator_specs(load_profiles(Path(tmp) / "profiles.json"), seed=seed)
        for k, participant in enumerate(participants):
            for session, target in (("a", "manual"), ("b", "heldout")):
                shutil.copytree(manual / f"session-{session}" / "logs" / f"driver-{k}", out / participant / target)
            held = load_episode(out / participant / "heldout" / "following.parquet")
            for pilot in PAPER_EFFECTS:
                drive_logged(out / participant / "rides" / pilot / "drive.parquet", specs[str(k)][pilot],
                             held.metadata["config"], int(held.metadata["seed"]),
                             {"driver_id": participant, "algorithm": pilot})


def synthesise_study(out: str | os.PathLike[str], n_participants: int = 3, *, seed: int = 0,
                     ride_duration_s: float = 300.0, drives: int | None = None) -> Path:
    """Write a study folder of ``n_participants`` (``p01``, ``p02``, ...) into ``out``.

    Participants alternate between EDF ECG recordings and RR-interval CSVs; ``truth.csv``
    holds every ride's mean RRI (of the generated series) and generating LF/HF. Each
    participant's RRI and LF/HF are the paper's pilot means scaled by a per-participant
    factor (sd 3 % and 20 %), so every participant shows the paper's ordering.

    Args:
        drives: how many participants (the first ones) also get the manual, held-out and
            ride drive logs (simulation, a few seconds per participant); default all.
    """
    out = ensure_folder(out)
    rng = np.random.default_rng(seed)
    participants = [f"p{k + 1:02d}" for k in range(n_participants)]
    truth = []
    for k, participant in enumerate(participants):
        rri_scale, ratio_scale = 1.0 + 0.03 * rng.standard_normal(), float(np.exp(0.2 * rng.standard_normal()))
        for pilot, (rri_s, lf_hf, _) in PAPER_EFFECTS.items():
            rr = synthetic_rr_ms(rri_s * rri_scale, lf_hf * ratio_scale, ride_duration_s, rng)
            ride = ensure_folder(out / participant / "rides" / pilot)
            if k % 2 == 0:
                rr = write_synthetic_ecg_edf(rr, ride / "ecg.edf", rng=rng)
            else:
                atomic_write_text(ride / "rr.csv", "rr_ms\n" + "\n".join(f"{v:.1f}" for v in rr) + "\n")
            truth.append({"participant": participant, "pilot": pilot, "mean_rri_s": float(rr.mean()) / 1000.0,
                          "lf_hf": lf_hf * ratio_scale, "n_intervals": int(rr.size)})
        atomic_write_text(out / participant / "questionnaire.csv", _answers(participant, rng))
    atomic_write_text(out / TRUTH_FILE, pd.DataFrame(truth).to_csv(index=False))
    with_drives = participants[: n_participants if drives is None else drives]
    if with_drives:
        _drives(out, with_drives, seed)
    return out
