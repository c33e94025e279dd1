"""Held-out scores: a pilot's drive against what the driver did on the same scenario realisation.

:func:`heldout_metrics` compares two FollowingDriving logs of one scenario realisation
(same script, same seed): the pilot's run and the human's own held-out drive. Lateral:
RMS difference over the samples both spent following a settled leader, raw and with each
run's mean offset removed (the shape of the response, without the driver's personal lane
centre, which no pilot models); longitudinal: the difference of the steady time headways
per stage; plus the pilot's safety and comfort gates. Definitions: ``docs/validation.md``.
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

__all__ = ["HeldoutMetrics", "heldout_metrics", "HELDOUT_MEASURES"]

#: The columns of the held-out tables compared across pilots, the primary one first.
HELDOUT_MEASURES = ("heldout_distance", "lateral_rms_centred_m", "lateral_rms_m", "mean_headway_error_s")


@dataclass(frozen=True)
class HeldoutMetrics:
    """One run scored against the human's held-out drive (see the module docstring).

    ``heldout_distance`` is :func:`~experiments.analysis.metrics.preference_distance` of the
    centred lateral RMS and the mean headway error, with the run's safety penalty.
    """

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
    kept = np.asarray(steady_headways_s(run, cases, n_stages))
    wanted = np.asarray(steady_headways_s(human, cases, n_stages))
    errors = tuple(float(e) for e in np.abs(kept - wanted))
    # A stage the human followed in but the run has no steady headway for (it never closed
    # up, or it ended early) is a failure, not a stage to skip: the run gets no mean error
    # and so no distance, rather than a distance from its easy stages alone.
    missed = bool(np.any(np.isfinite(wanted) & ~np.isfinite(kept)))
    mean_error = float(np.nanmean(errors)) if np.isfinite(errors).any() and not missed else float("nan")
    gates = safety_and_comfort(run, run_settled)
    distance = preference_distance(centred, mean_error, gates["collision"], gates["boundary_crossing_share"])
    return HeldoutMetrics(
        lateral_rms_m=raw, lateral_rms_centred_m=centred, headway_error_s=errors, mean_headway_error_s=mean_error,
        heldout_distance=distance, following_samples=int(following.sum()), collision=gates["collision"],
        boundary_crossing_share=gates["boundary_crossing_share"], min_gap_m=gates["min_gap_m"],
        min_ttc_s=gates["min_ttc_s"], rms_jerk_mps3=gates["rms_jerk_mps3"],
        peak_lateral_accel_mps2=gates["peak_lateral_accel_mps2"])
