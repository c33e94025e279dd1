"""The held-out validation: pilots against the human's own drive of the same realisation."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from controllers.profiles import DriverProfile, load_profiles
from experiments.analysis.heldout import heldout_metrics
from experiments.analysis.statistics import paired_comparison
from experiments.cli import main
from experiments.studies.comparators import COMPARATORS, comparator_specs
from experiments.studies.heldout import FLOOR, personalization_helps, run_heldout_validation
from experiments.studies.manual import run_manual_experiment
from experiments.studies.reproduce import QUICK_CONFIGS
from hwp_env.errors import DataFormatError
from hwp_env.logs import load_episode


def _profile(driver: str, style: str, alpha: float = 0.0, tau: float = 0.0) -> DriverProfile:
    return DriverProfile(driver, style, {90: 1.5, 120: 2.0}, alpha, tau)


def test_comparators_follow_their_definitions():
    profiles = [_profile("a", "affected", 0.8, 1.0), _profile("b", "affected", 0.4, 0.6),
                _profile("c", "affected", 0.6, 1.4), _profile("u", "unaffected")]
    specs = comparator_specs(profiles, seed=3)
    assert list(specs["a"]) == list(COMPARATORS)
    average = specs["a"]["population-average"].lateral
    assert (average.alpha, average.tau_s) == pytest.approx((0.6, 1.0))
    assert specs["u"]["population-average"].lateral.kind == "typical"
    assert (specs["b"]["style-only"].lateral.alpha, specs["b"]["style-only"].lateral.tau_s) == (0.5, 1.0)
    assert all(specs[d]["lane-centring"].lateral.kind == "typical" for d in specs)
    partners = {d: specs[d]["shuffled"].lateral.alpha for d in ("a", "b", "c")}
    assert sorted(partners.values()) == [0.4, 0.6, 0.8] and all(partners[d] != p.alpha for d, p in
                                                                  zip("abc", profiles[:3]))
    assert specs["u"]["shuffled"] is None  # the only unaffected driver has nobody to swap with


def _table(driver, leader, ego, settled, headway=2.0):
    n = len(leader)
    cases = [{"index": 0, "stage_index": 0, "offset_index": 0, "start_s": 0.0, "end_s": (n - 1) * 0.02}]
    return pd.DataFrame({
        "step": np.arange(n), "time_s": np.arange(n) * 0.02, "ego_lateral_offset_m": ego,
        "leader_lateral_offset_m": leader, "leader_settled": settled, "time_headway_s": np.full(n, headway),
        "gap_m": np.full(n, 40.0), "ego_speed_mps": np.full(n, 25.0), "leader_speed_mps": np.full(n, 25.0),
        "ego_accel_mps2": np.zeros(n), "ego_heading_rad": np.zeros(n), "collision": np.zeros(n, bool),
        "safe_boundary_crossed": np.zeros(n, bool), "stage_index": np.zeros(n, np.int16)}), cases


def test_heldout_metrics_in_closed_form():
    n = 500
    t = np.arange(n) * 0.02
    leader = 0.5 * np.sin(t)
    settled = np.ones(n, bool)
    human, cases = _table("d", leader, 0.1 + 0.3 * np.sin(t - 0.5), settled)
    same, _ = _table("d", leader, 0.1 + 0.3 * np.sin(t - 0.5), settled, headway=2.3)
    centred, _ = _table("d", leader, np.zeros(n), settled)
    m = heldout_metrics(same, human, cases, 1)
    assert m.lateral_rms_m == 0.0 and m.lateral_rms_centred_m == 0.0
    assert m.headway_error_s == pytest.approx((0.3,)) and m.heldout_distance == pytest.approx(1.0)
    c = heldout_metrics(centred, human, cases, 1)
    y = 0.1 + 0.3 * np.sin(t - 0.5)
    assert c.lateral_rms_m == pytest.approx(np.sqrt(np.mean(y ** 2)))
    assert c.lateral_rms_centred_m == pytest.approx(np.sqrt(np.mean((y - y.mean()) ** 2)))
    gone, _ = _table("d", leader, 0.1 + 0.3 * np.sin(t - 0.5), settled, headway=2.3)
    gone.loc[gone["time_s"] >= 5.0, "time_headway_s"] = np.nan  # never a headway in stage 1
    two = [dict(cases[0], end_s=5.0), dict(cases[0], index=1, stage_index=1, start_s=5.0)]
    missed = heldout_metrics(gone, human, two, 2)
    assert missed.headway_error_s[0] == pytest.approx(0.3) and np.isnan(missed.headway_error_s[1])
    assert np.isnan(missed.mean_headway_error_s) and np.isnan(missed.heldout_distance)
    human_gone, _ = _table("d", leader, 0.1 + 0.3 * np.sin(t - 0.5), settled)
    human_gone.loc[human_gone["time_s"] >= 5.0, "time_headway_s"] = np.nan  # neither has stage 1: scored on 0
    assert heldout_metrics(gone, human_gone, two, 2).heldout_distance == pytest.approx(1.0)
    other, _ = _table("d", leader + 0.2, np.zeros(n), settled)
    with pytest.raises(DataFormatError, match="not the same scenario realisation"):
        heldout_metrics(other, human, cases, 1)


def test_paired_comparison_in_closed_form():
    r = paired_comparison([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], [2.0, 3.0, 4.0, 5.0, 6.0, 7.5], names=("P", "x"))
    assert r.rank_biserial == -1.0 and r.wilcoxon_p == pytest.approx(0.03125) and r.a_lower_share == 1.0
    assert r.mean_difference == pytest.approx(-13 / 12) and r.ci_high <= -1.0 and r.a_better
    tied = paired_comparison([1.0, 2.0], [1.0, 2.0])
    assert tied.n_tied == 2 and tied.wilcoxon_p == 1.0 and not tied.a_better


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    """Two sessions of the same four drivers on a shortened scenario, personalized on A."""
    root = tmp_path_factory.mktemp("sessions")
    run_manual_experiment(root, "table2", 0, progress=False, scenario_configs=QUICK_CONFIGS, max_drivers=4,
                          sessions=2)
    assert main(["personalize", str(root / "session-a"), "--out", str(root / "profiles.json")]) == 0
    return root


def test_every_pilot_drives_the_heldout_realisation_and_is_scored(sessions, tmp_path, capsys):
    profiles = load_profiles(sessions / "profiles.json")
    result = run_heldout_validation(tmp_path / "v", profiles, sessions / "session-b", progress=False)
    table = result.metrics
    assert set(table["driver_id"]) == {p.driver_id for p in profiles}
    assert set(table["pilot"]) <= {*COMPARATORS, FLOOR} and {"P", FLOOR} <= set(table["pilot"])
    floor = table[table["pilot"] == FLOOR]
    assert (floor["lateral_rms_centred_m"] > 0).all()  # a second drive is never the same drive
    for row in table[table["pilot"] == "P"].itertuples():
        run = load_episode(tmp_path / "v" / "runs" / f"driver-{row.driver_id}" / f"{row.run}.parquet")
        human = load_episode(sessions / "session-b" / "logs" / f"driver-{row.driver_id}" / "following.parquet")
        assert run.metadata["seed"] == human.metadata["seed"]  # the same realisation
        assert np.allclose(run.data["leader_lateral_offset_m"].dropna().to_numpy()[:50],
                           human.data["leader_lateral_offset_m"].dropna().to_numpy()[:50], atol=1e-3)
    shared = table.groupby("driver_id")["run"].nunique()
    assert (shared < table.groupby("driver_id")["pilot"].nunique()).all()  # identical pilots ran once
    assert {"P", "population-average", "shuffled"} <= set(result.statistics["comparator"]) | {"P"}
    assert personalization_helps(result.statistics) in (True, False, None)
    for name in ("heldout-metrics.csv", "heldout-statistics.csv", "heldout.md"):
        assert (tmp_path / "v" / name).stat().st_size > 100
    # The command resumes: a rerun drives nothing and writes the same tables.
    before = (tmp_path / "v" / "heldout-metrics.csv").read_bytes()
    assert main(["validate", "--profiles", str(sessions / "profiles.json"), "--heldout", str(sessions / "session-b"),
                 "--out", str(tmp_path / "v"), "--no-progress"]) == 0
    assert "0 run now" in capsys.readouterr().out and (tmp_path / "v" / "heldout-metrics.csv").read_bytes() == before
