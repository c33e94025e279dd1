"""hwp power: simulated held-out studies per design, and the validation's own controls."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from experiments.cli import main
from experiments.studies.power import PowerArgs, power_table, run_power
from experiments.studies.reproduce import QUICK_CONFIGS
from hwp_env.errors import ConfigError
from personalization.discovery import find_driver_logs
from personalization.provenance import fitted_provenance, read_provenance


def test_power_table_counts_the_verdicts_of_each_design():
    replicates = pd.DataFrame({
        "participants": [4, 4, 4, 4, 8, 8], "replicate": [0, 1, 2, 3, 0, 1],
        "comparator": ["population-average"] * 6, "endpoint": ["response_mismatch_m"] * 6,
        "verdict": ["helps", "inconclusive", "inconclusive", "equivalent", "helps", "helps"],
        "estimate": [-0.02, -0.01, 0.0, 0.001, -0.02, -0.03]})
    table = power_table(replicates)
    four = table[table["participants"] == 4].iloc[0]
    assert (four["replicates"], four["share_helps"], four["share_inconclusive"], four["share_equivalent"],
            four["share_harms"]) == (4, 0.25, 0.5, 0.25, 0.0)
    eight = table[table["participants"] == 8].iloc[0]
    assert eight["share_helps"] == 1.0 and eight["median_estimate"] == pytest.approx(-0.025)


@pytest.mark.parametrize("kwargs, message", [
    ({"population": "table2"}, "a power analysis draws independent drivers; use one of random, null, uniform"),
    ({"participants": (1, 4)}, "must list distinct integers >= 2"),
    ({"replicates": 0}, "--replicates 0 must be a positive integer"),
    ({"noise": "loud"}, "--noise 'loud' must be one of literature, low"),
    ({"comparators": ("shuffled",)}, "unknown comparator 'shuffled'"),
])
def test_bad_power_inputs_are_refused_before_anything_runs(tmp_path, kwargs, message):
    args = {"population": "random", "out": str(tmp_path / "p"), "participants": (2, 3), "replicates": 1, **kwargs}
    with pytest.raises(ConfigError, match=message):
        run_power(PowerArgs(**args))
    assert not (tmp_path / "p").exists()


def test_power_simulates_whole_studies_and_resumes(tmp_path):
    args = PowerArgs(population="random", out=str(tmp_path / "p"), participants=(3, 4), replicates=2, seed=1,
                     progress=False, scenario_configs=QUICK_CONFIGS)
    table = run_power(args)
    assert set(table["participants"]) == {3, 4} and (table["replicates"] == 2).all()
    shares = table[[f"share_{v}" for v in ("helps", "equivalent", "harms", "inconclusive")]].sum(axis=1)
    assert shares.round(12).eq(1.0).all()
    replicates = pd.read_csv(tmp_path / "p" / "power-replicates.csv")
    # Replicate r of each design is drawn from its own block of drivers: 2 studies of 4 drivers use 8 drivers.
    manual = json.loads((tmp_path / "p" / "manual" / "session-a" / "manifest.json").read_text())
    assert len({u["driver_id"] for u in manual["units"]}) == 8
    assert (tmp_path / "p" / "designs" / "n3" / "replicate-1" / "validation" / "heldout-verdict.json").is_file()
    # Each replicate's profiles record the drivers and logs of session A they were fitted on (replicate 1: 4, 5, 6).
    session_a = tmp_path / "p" / "manual" / "session-a"
    fitted = [d for d in find_driver_logs(session_a) if d.driver_id in ("4", "5", "6")]
    assert read_provenance(tmp_path / "p" / "designs" / "n3" / "replicate-1" / "profiles.json") == \
        fitted_provenance(fitted, session_a)
    assert (tmp_path / "p" / "power.png").stat().st_size > 1000 and len(replicates) > 0
    before = (tmp_path / "p" / "power.csv").read_bytes()
    assert run_power(args).equals(table) and (tmp_path / "p" / "power.csv").read_bytes() == before
    with pytest.raises(ConfigError, match="holds a power analysis with other inputs \\(replicates\\)"):
        run_power(PowerArgs(**{**args.__dict__, "replicates": 3}))


def test_the_controls_never_say_personalization_helps_laterally(tmp_path):
    """uniform:N (everybody the same response) and null:N (nobody responds)."""
    for kind in ("uniform", "null"):
        args = PowerArgs(population=kind, out=str(tmp_path / kind), participants=(6,), replicates=1, seed=2,
                         progress=False, scenario_configs=QUICK_CONFIGS)
        table = run_power(args)
        lateral = table[table["endpoint"] == "response_mismatch_m"]
        assert (lateral["share_helps"] == 0.0).all(), kind


def test_power_command_prints_the_headline_shares(tmp_path, capsys):
    assert main(["power", "--population", "random", "--participants", "2,x", "--out", str(tmp_path / "p")]) == 2
    assert "'2,x' must be comma-separated integers, e.g. 8,16,32" in capsys.readouterr().err
