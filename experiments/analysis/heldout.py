"""Held-out scores: a pilot's drive against what the driver did on the same scenario realisation.

:func:`heldout_metrics` compares two FollowingDriving logs of one scenario realisation
(same script, same seed): the pilot's run and the human's own held-out drive. The
endpoints: the **response mismatch** (each case's lateral response from its own baseline,
averaged over the cases of the same leader motion, so most of the human's lane wander
cancels; RMS of pilot minus human), the **static gain** difference (the response at the
end of each hold over the leader's offset) and the **headway error** (steady time headway
per stage over the whole following of the stage); besides them the RMS difference over
every following sample (raw and centred), the pilot's safety and comfort gates and the
held-out distance that sums them. Definitions and windows: ``docs/validation.md``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd

from experiments.analysis.metrics import (
    check_following_table,
    preference_distance,
    safety_and_comfort,
    steady_headways_s,
)
from hwp_env.errors import DataFormatError

__all__ = ["BASELINE_S", "ENDPOINTS", "GAIN_WINDOW_S", "HELDOUT_MEASURES", "SMALLEST_EFFECTS", "HeldoutMetrics",
           "case_responses", "heldout_metrics", "response_mismatch_m", "static_gain"]

#: Endpoint -> the smallest difference of interest (its unit; docs/validation.md, "smallest effects").
SMALLEST_EFFECTS: dict[str, float] = {
    "response_mismatch_m": 0.010, "mean_headway_error_s": 0.1, "alpha_error": 0.1, "tau_error_s": 0.2,
    "gain_error": 0.1, "heldout_distance": 0.1, "lateral_rms_centred_m": 0.010,
}
#: The endpoints given verdicts, lower is better: the lateral and the longitudinal one
#: first (the headline's first), then the secondary ones (``alpha_error`` and ``tau_error_s``
#: are the pilot's parameters against the driver's session-B fit, added by the validation)
#: and the summaries.
ENDPOINTS = ("response_mismatch_m", "mean_headway_error_s", "alpha_error", "tau_error_s", "gain_error",
             "heldout_distance", "lateral_rms_centred_m")
#: The endpoints :func:`heldout_metrics` computes from the two logs alone.
HELDOUT_MEASURES = tuple(e for e in ENDPOINTS if e not in ("alpha_error", "tau_error_s"))
#: A case's baseline: the ego's mean offset over this long before the leader starts to move [s].
BASELINE_S = 1.0
#: The static gain is read over the last this-many seconds of each hold [s].
GAIN_WINDOW_S = 1.0


@dataclass(frozen=True)
class HeldoutMetrics:
    """One run scored against the human's held-out drive (see the module docstring).

    ``heldout_distance`` is :func:`~experiments.analysis.metrics.preference_distance` of the
    centred lateral RMS and the mean headway error, with the run's safety penalty;
    ``static_gain`` is the run's own, ``gain_error`` its difference from the human's.
    """

    response_mismatch_m: float
    static_gain: float
    gain_error: float
    lateral_rms_m: float
    lateral_rms_centred_m: float
    headway_error_s: tuple[float, ...]
    mean_headway_error_s: float
    heldout_distance: float
    following_samples: int
    collision: bool
    boundary_crossing_share: float
    min_gap_m: float
    min_ttc_s: float
    rms_jerk_mps3: float
    peak_lateral_accel_mps2: float

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        for k, value in enumerate(out.pop("headway_error_s")):
            out[f"headway_error_stage{k}_s"] = value
        return out


def heldout_metrics(run: pd.DataFrame, human: pd.DataFrame, cases: Sequence[Mapping[str, Any]],
                    n_stages: int) -> HeldoutMetrics:
    """Score ``run`` against the human's drive ``human`` of the same scenario realisation.

    Samples are matched by their ``step``; an episode that ended early is scored on the
    part both drove. A run without a steady headway in a stage where the human has one
    has a NaN mean headway error and distance (unscored).

    Raises:
        DataFormatError: a table is not a following episode, or the two share no
            following sample (not the same scenario realisation).
    """
    run_settled = check_following_table(run)
    check_following_table(human)
    both = pd.merge(run[["step", "ego_lateral_offset_m", "leader_settled", "leader_lateral_offset_m"]],
                    human[["step", "ego_lateral_offset_m", "leader_settled", "leader_lateral_offset_m"]],
                    on="step", suffixes=("_run", "_human"))
    following = both["leader_settled_run"].to_numpy(bool) & both["leader_settled_human"].to_numpy(bool)
    if not following.any():
        raise DataFormatError("the run and the human's drive share no following sample; "
                              "score a run on the human's own scenario realisation (same config and seed)")
    leader_gap = np.abs(both["leader_lateral_offset_m_run"] - both["leader_lateral_offset_m_human"])[following]
    if float(leader_gap.max()) > 0.05:
        raise DataFormatError(f"the leader moved differently in the two drives (by up to {leader_gap.max():.2f} m); "
                              "they are not the same scenario realisation")
    y_run = both["ego_lateral_offset_m_run"].to_numpy(float)[following]
    y_human = both["ego_lateral_offset_m_human"].to_numpy(float)[following]
    raw = float(np.sqrt(np.mean((y_run - y_human) ** 2)))
    centred = float(np.sqrt(np.mean(((y_run - y_run.mean()) - (y_human - y_human.mean())) ** 2)))
    run_responses, human_responses = case_responses(run, cases), case_responses(human, cases)
    mismatch = response_mismatch_m(run_responses, human_responses)
    run_gain, human_gain = static_gain(run, cases), static_gain(human, cases)
    # The whole steady following of each stage (every case window): three correlation
    # times of the perception error instead of one (docs/validation.md, "headway").
    kept = np.asarray(steady_headways_s(run, cases, n_stages, n_cases=None))
    wanted = np.asarray(steady_headways_s(human, cases, n_stages, n_cases=None))
    errors = tuple(float(e) for e in np.abs(kept - wanted))
    # A stage the human followed in but the run has no steady headway for (it never closed
    # up, or it ended early) is a failure, not a stage to skip: the run gets no mean error
    # and so no distance, rather than a distance from its easy stages alone.
    missed = bool(np.any(np.isfinite(wanted) & ~np.isfinite(kept)))
    mean_error = float(np.nanmean(errors)) if np.isfinite(errors).any() and not missed else float("nan")
    gates = safety_and_comfort(run, run_settled)
    distance = preference_distance(centred, mean_error, gates["collision"], gates["boundary_crossing_share"])
    return HeldoutMetrics(
        response_mismatch_m=mismatch, static_gain=run_gain, gain_error=abs(run_gain - human_gain),
        lateral_rms_m=raw, lateral_rms_centred_m=centred, headway_error_s=errors, mean_headway_error_s=mean_error,
        heldout_distance=distance, following_samples=int(following.sum()), collision=gates["collision"],
        boundary_crossing_share=gates["boundary_crossing_share"], min_gap_m=gates["min_gap_m"],
        min_ttc_s=gates["min_ttc_s"], rms_jerk_mps3=gates["rms_jerk_mps3"],
        peak_lateral_accel_mps2=gates["peak_lateral_accel_mps2"])


def case_responses(data: pd.DataFrame, cases: Sequence[Mapping[str, Any]]) -> dict[int, list[np.ndarray]]:
    """Each case's lateral response from its own baseline, grouped by leader motion.

    The response of a case is the ego's offset over the case window (``start_s`` to
    ``end_s`` of its label) minus its baseline, the mean offset over the
    :data:`BASELINE_S` before the window (the first sample where the episode has none):
    the driver's lane centre and the wander's slow part drop out. Cases with the same
    ``offset_index`` are the same leader motion (every stage repeats the stage's cases).
    A case the episode did not reach, or one with a missing offset, is left out.

    Returns:
        ``offset_index`` -> the responses of its cases [m], in stage order.
    """
    y = data["ego_lateral_offset_m"].to_numpy(dtype=float)
    out: dict[int, list[np.ndarray]] = {}
    for case, window, baseline in _reached_cases(data, sorted(cases, key=lambda c: float(c["start_s"]))):
        response = y[window]
        if not np.isfinite(response).all() or not np.isfinite(baseline):
            continue
        out.setdefault(int(case["offset_index"]), []).append(response - baseline)
    return out


def _reached_cases(data: pd.DataFrame, cases: Sequence[Mapping[str, Any]]):
    """``(case, window mask, baseline)`` of every case the episode reached to its end; the
    baseline is the ego's mean offset over the :data:`BASELINE_S` before the window (its
    first sample where the episode has none)."""
    t = data["time_s"].to_numpy(dtype=float)
    y = data["ego_lateral_offset_m"].to_numpy(dtype=float)
    for case in cases:
        start, end = float(case["start_s"]), float(case["end_s"])
        window = (t >= start) & (t < end)
        before = (t >= start - BASELINE_S) & (t < start)
        if not window.any() or t[-1] < end - 1e-6:
            continue
        yield case, window, float(np.mean(y[before])) if before.any() else float(y[window][0])


def _mean_response(responses: Sequence[np.ndarray], length: int) -> np.ndarray:
    return np.mean([r[:length] for r in responses], axis=0)


def response_mismatch_m(run: Mapping[int, Sequence[np.ndarray]], human: Mapping[int, Sequence[np.ndarray]]) -> float:
    """RMS difference of the mean responses per leader motion (:func:`case_responses`) [m].

    For every motion both drives have, each drive's responses are averaged over its cases
    (cut to the shortest), the two means subtracted; the RMS runs over all motions'
    samples. NaN when the drives share no motion.
    """
    squares = []
    for motion in sorted(set(run) & set(human)):
        length = min(len(r) for r in (*run[motion], *human[motion]))
        squares.append((_mean_response(run[motion], length) - _mean_response(human[motion], length)) ** 2)
    return float(np.sqrt(np.mean(np.concatenate(squares)))) if squares else float("nan")


def static_gain(data: pd.DataFrame, cases: Sequence[Mapping[str, Any]]) -> float:
    """Mean over cases of the response at the end of the hold over the leader's offset [-].

    Per case: the ego's mean response (from the case's baseline, as in
    :func:`case_responses`) over the last :data:`GAIN_WINDOW_S` of the hold, the leader's
    plateau (where its offset is within 1 mm of its extreme), divided by that extreme
    offset. A model-free size of the response: Eq. 5's alpha for a delay shorter than the
    hold minus the window. NaN without a reached case.
    """
    t = data["time_s"].to_numpy(dtype=float)
    y = data["ego_lateral_offset_m"].to_numpy(dtype=float)
    leader = data["leader_lateral_offset_m"].to_numpy(dtype=float)
    gains = []
    for _, window, baseline in _reached_cases(data, cases):
        lead = leader[window]
        extreme = float(lead[np.nanargmax(np.abs(lead))]) if np.isfinite(lead).any() else 0.0
        if abs(extreme) < 1e-3:
            continue
        plateau = np.flatnonzero(np.abs(lead - extreme) <= 1e-3)
        tail = t[window][plateau] > t[window][plateau[-1]] - GAIN_WINDOW_S
        gains.append((float(np.mean(y[window][plateau][tail])) - baseline) / extreme)
    return float(np.mean(gains)) if gains else float("nan")
