"""Figures and measured numbers of the human-driver models (docs/human-driver-model.md, "Measured").

Usage::

    hwp manual --population random:16 --seed 0 --human-model two-point --out runs/two-point
    python docs/figures/human_models.py runs/eq5 runs/two-point runs/intermittent runs/nonlinear

Each argument is a single-session ``hwp manual`` folder. For each, prints the responders,
the realised free-driving SDLP, the error of the kept headway against T_p per stage, and
an Eq. 5 fit of the responders (best delay on a 0.02 s grid, least-squares gain, over all
cases), and writes ``docs/figures/human-model-<model>.png``: ego and leader offset over
the 100 km/h stage for a responder and a non-responder.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from controllers.profiles import load_profiles  # noqa: E402
from experiments.analysis.figures import save_figure  # noqa: E402
from experiments.studies.manual import driver_log_paths  # noqa: E402
from experiments.studies.population import lateral_params  # noqa: E402
from hwp_env.logs import GAZE_AOIS, GAZE_SCHEMA, load_episode, load_table  # noqa: E402
from hwp_env.scenario import steady_following_window  # noqa: E402

FIGURES = Path(__file__).resolve().parent
DT = 0.02
SHOWN_STAGE = 1


def _eq5_fit(data, cases) -> tuple[float, float]:
    y, leader = data["ego_lateral_offset_m"].to_numpy(), data["leader_lateral_offset_m"].to_numpy()
    best = (np.inf, 0.0, 0.0)
    for tau in np.arange(0.0, 2.001, 0.02):
        d = int(round(tau / DT))
        xs, ys = [], []
        for case in cases:
            i0, i1 = int(round(case["start_s"] / DT)), int(round(case["end_s"] / DT))
            xs.append(leader[i0 - d:i1 - d] - leader[i0])
            ys.append(y[i0:i1] - y[i0 - 50:i0].mean())
        x, target = np.concatenate(xs), np.concatenate(ys)
        gain = float(x @ target / (x @ x))
        best = min(best, (float(((target - gain * x) ** 2).sum()), tau, gain))
    return best[1], best[2]


def _describe(profile) -> str:
    lateral = lateral_params(profile)
    if lateral is None:
        return f"eq5 {profile.style}, alpha {profile.alpha:g}, tau {profile.tau_s:g} s"
    skip = {"model", "far_preview_s", "leader_blend_in_s", "leader_blend_out_s"}
    values = ", ".join(f"{k} {v:.3g}" for k, v in lateral.to_dict().items() if k not in skip)
    return f"{lateral.model}: {values}"


def report(folder: Path) -> None:
    profiles = load_profiles(folder / "truth.json")
    run = json.loads((folder / "manifest.json").read_text())["run"]
    model = run.get("human_model", "eq5")
    responders = [p for p in profiles if p.style == "affected"]
    print(f"\n## {folder} ({model}): {len(responders)} of {len(profiles)} drivers respond to the leader")
    sdlp, errors, fits = [], {}, []
    for profile in profiles:
        paths = driver_log_paths(folder, profile.driver_id)
        free = load_episode(paths["free"]).data
        sdlp.append(float(free["ego_lateral_offset_m"].to_numpy()[500:].std()))
        following = load_episode(paths["following"])
        data, cases = following.data, following.metadata["cases"]
        t, headway = data["time_s"].to_numpy(), data["time_headway_s"].to_numpy(dtype=float)
        for stage in sorted({c["stage_index"] for c in cases}):
            band = int(round(following.metadata["config"]["stage_speeds_kmh"][stage]))
            start, end = steady_following_window(cases, stage)
            window = (t >= start) & (t < end)
            errors.setdefault(band, []).append(float(np.nanmean(headway[window])) - profile.time_headway_s[band])
        if profile.style == "affected":
            fits.append(_eq5_fit(data, cases))
    sdlp = np.array(sdlp)
    print(f"free-driving SDLP [m]: mean {sdlp.mean():.3f}, SD {sdlp.std():.3f}, range {sdlp.min():.3f}-"
          f"{sdlp.max():.3f}")
    print("headway error (steady window mean - T_p) [s] per stage: " + "; ".join(
        f"{band} km/h mean {np.mean(e):+.3f}, mean |e| {np.mean(np.abs(e)):.3f}, max |e| {np.max(np.abs(e)):.3f}"
        for band, e in sorted(errors.items())))
    if fits:
        taus, gains = np.array(fits).T
        print(f"Eq. 5 fit of the responders: gain median {np.median(gains):.2f} (range {gains.min():.2f}-"
              f"{gains.max():.2f}), delay median {np.median(taus):.2f} s (range {taus.min():.2f}-{taus.max():.2f})")
    # The strongest responder (largest nominal gain label) and the first driver who does not respond.
    shown = sorted(responders, key=lambda p: -p.alpha)[:1] + [p for p in profiles if p.style != "affected"][:1]
    fig, axes = plt.subplots(len(shown), 1, figsize=(11, 3.2 * len(shown)), sharex=True, squeeze=False)
    for ax, profile in zip(axes[:, 0], shown):
        episode = load_episode(driver_log_paths(folder, profile.driver_id)["following"])
        data, cases = episode.data, [c for c in episode.metadata["cases"] if c["stage_index"] == SHOWN_STAGE]
        t = data["time_s"].to_numpy()
        window = (t >= cases[0]["start_s"] - 5.0) & (t <= cases[-1]["end_s"])
        for i, case in enumerate(cases):
            ax.axvspan(case["start_s"], case["end_s"], color="0.9" if i % 2 else "0.95", lw=0)
        leader = data["leader_lateral_offset_m"].where(data["leader_settled"])
        ax.plot(t[window], leader.to_numpy()[window], "--", color="tab:blue", label="leader offset in its lane")
        ax.plot(t[window], data["ego_lateral_offset_m"].to_numpy()[window], color="tab:red", label="ego offset")
        ax.axhline(0.0, color="0.5", lw=0.5)
        if model == "intermittent":  # the front glances that gate the response
            gaze = load_table(driver_log_paths(folder, profile.driver_id)["following_gaze"], GAZE_SCHEMA).data
            gt, front = gaze["time_s"].to_numpy(), gaze["aoi"].to_numpy() == GAZE_AOIS.index("front")
            shown_gaze = (gt >= t[window][0]) & (gt <= t[window][-1])
            ax.fill_between(gt[shown_gaze], -0.55, -0.5, where=front[shown_gaze], color="tab:green", lw=0,
                            label="gaze on the leader")
        ax.set_ylabel("lateral offset [m]")
        ax.set_ylim(-0.56, 0.66)
        ax.set_title(f"driver {profile.driver_id} ({'responds' if profile.style == 'affected' else 'does not respond'}"
                     f"): {_describe(profile)}", fontsize=9)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    band = int(round(episode.metadata["config"]["stage_speeds_kmh"][SHOWN_STAGE]))
    fig.suptitle(f"human model {model}: the {band} km/h stage ({folder.name})")
    path = save_figure(fig, FIGURES / f"human-model-{model}.png")
    print(f"figure: {path}")


if __name__ == "__main__":
    for argument in sys.argv[1:]:
        report(Path(argument))
