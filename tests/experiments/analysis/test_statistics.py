"""Tests of experiments.analysis.statistics against hand-computed textbook values and scipy."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import scipy.stats

from experiments.analysis.statistics import (
    compare_conditions,
    friedman_with_posthoc,
    holm_adjust,
    one_way_anova,
    repeated_measures_anova,
    subjects_by_conditions,
)
from hwp_env.errors import DataFormatError

# 4 subjects x 3 conditions, worked by hand:
#   condition means 2, 4, 6; subject means 3, 4, 5, 4; grand mean 4
#   SS_total = 42, SS_cond = 4 * (4 + 0 + 4) = 32, SS_subj = 3 * (1 + 0 + 1 + 0) = 6
#   SS_error = 42 - 32 - 6 = 4, df = (2, 6), F = (32 / 2) / (4 / 6) = 24
#   p = (1 + 2 F / 6) ** (-6 / 2) = 9 ** -3 = 1 / 729 (closed form of the F(2, d2) tail)
#   One-way (ignoring subjects): SS_within = 42 - 32 = 10, df = (2, 9), F = 16 / (10 / 9) = 14.4
TEXTBOOK = pd.DataFrame(
    {"A": [1, 2, 3, 2], "B": [3, 3, 6, 4], "C": [5, 7, 6, 6]},
    index=pd.Index(["s1", "s2", "s3", "s4"], name="driver_id"),
)


def _long(wide: pd.DataFrame) -> pd.DataFrame:
    return wide.reset_index().melt(id_vars="driver_id", var_name="algorithm", value_name="y")


def test_repeated_measures_anova_matches_hand_computation():
    res = repeated_measures_anova(TEXTBOOK)
    assert res.df == (2, 6)
    assert res.ss_conditions == pytest.approx(32.0)
    assert res.ss_subjects == pytest.approx(6.0)
    assert res.ss_error == pytest.approx(4.0)
    assert res.f == pytest.approx(24.0)
    assert res.p == pytest.approx(1 / 729)
    assert res.means == pytest.approx({"A": 2.0, "B": 4.0, "C": 6.0})
    assert res.n_subjects == 4


def test_repeated_measures_anova_long_format_equals_wide():
    wide = repeated_measures_anova(TEXTBOOK)
    long = repeated_measures_anova(
        _long(TEXTBOOK), subject="driver_id", condition="algorithm", value="y"
    )
    assert long.f == pytest.approx(wide.f) and long.p == pytest.approx(wide.p)


def test_repeated_measures_removes_subject_offsets():
    # Adding a per-subject constant changes nothing in RM ANOVA but weakens one-way ANOVA.
    shifted = TEXTBOOK.add(np.array([0, 10, 20, 30]), axis=0)
    assert repeated_measures_anova(shifted).f == pytest.approx(24.0)
    assert one_way_anova({c: shifted[c] for c in shifted}).p > 0.5


def test_one_way_anova_matches_hand_computation_and_scipy():
    groups = {c: TEXTBOOK[c].tolist() for c in TEXTBOOK}
    res = one_way_anova(groups)
    assert res.f == pytest.approx(14.4)
    assert res.df == (2, 9)
    assert res.p == pytest.approx(scipy.stats.f.sf(14.4, 2, 9))
    assert res.means == pytest.approx({"A": 2.0, "B": 4.0, "C": 6.0})
    assert res.n == {"A": 4, "B": 4, "C": 4}


def test_holm_adjust_step_down():
    assert holm_adjust([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm_adjust([0.5, 0.9]) == pytest.approx([1.0, 1.0])


def test_friedman_with_posthoc_matches_scipy():
    rng = np.random.default_rng(7)
    wide = pd.DataFrame(
        {"P": rng.normal(0.0, 1, 16), "C1": rng.normal(0.8, 1, 16), "C2": rng.normal(1.2, 1, 16)}
    )
    res = friedman_with_posthoc(wide)
    ref = scipy.stats.friedmanchisquare(wide["P"], wide["C1"], wide["C2"])
    assert res.chi2 == pytest.approx(ref.statistic) and res.p == pytest.approx(ref.pvalue)
    assert res.df == 2 and res.n_subjects == 16
    assert [(t.a, t.b) for t in res.posthoc] == [("P", "C1"), ("P", "C2"), ("C1", "C2")]
    raw = [scipy.stats.wilcoxon(wide[t.a], wide[t.b]).pvalue for t in res.posthoc]
    assert [t.p for t in res.posthoc] == pytest.approx(raw)
    assert [t.p_holm for t in res.posthoc] == pytest.approx(holm_adjust(raw))


def test_friedman_identical_conditions_posthoc_p_is_one():
    wide = pd.DataFrame({"P": [1.0, 2, 3, 4], "C1": [1.0, 2, 3, 4], "C2": [2.0, 3, 4, 6]})
    res = friedman_with_posthoc(wide)
    assert res.posthoc[0].p == 1.0


def test_compare_conditions_runs_all_tests():
    res = compare_conditions(_long(TEXTBOOK), subject="driver_id", condition="algorithm", value="y")
    assert res.means == pytest.approx({"A": 2.0, "B": 4.0, "C": 6.0})
    assert res.one_way.f == pytest.approx(14.4)
    assert res.repeated.f == pytest.approx(24.0)
    assert res.friedman is not None and res.friedman.chi2 == pytest.approx(
        scipy.stats.friedmanchisquare(*TEXTBOOK.T.to_numpy()).statistic
    )
    two = compare_conditions(
        _long(TEXTBOOK[["A", "B"]]), subject="driver_id", condition="algorithm", value="y"
    )
    assert two.friedman is None


@pytest.mark.parametrize(
    ("groups", "match"),
    [
        ({"P": [1.0, 2.0]}, "at least 2 groups"),
        ({"P": [1.0, np.nan], "C1": [1.0, 2.0]}, "group 'P' contains NaN"),
        ({"P": [], "C1": [1.0, 2.0]}, "group 'P' is empty"),
        ({"P": [1.0], "C1": [2.0]}, "more observations than groups"),
    ],
)
def test_one_way_anova_errors(groups, match):
    with pytest.raises(DataFormatError, match=match):
        one_way_anova(groups)


def test_repeated_measures_errors():
    long = _long(TEXTBOOK)
    with pytest.raises(DataFormatError, match="unbalanced design: subject 's4' has no value"):
        repeated_measures_anova(long.iloc[:-1], subject="driver_id", condition="algorithm", value="y")
    with pytest.raises(DataFormatError, match="more than one value for condition"):
        repeated_measures_anova(
            pd.concat([long, long.iloc[:1]]), subject="driver_id", condition="algorithm", value="y"
        )
    with pytest.raises(DataFormatError, match="at least 2 conditions"):
        repeated_measures_anova(TEXTBOOK[["A"]])
    with pytest.raises(DataFormatError, match="no column 'score'"):
        repeated_measures_anova(long, subject="driver_id", condition="algorithm", value="score")
    with pytest.raises(DataFormatError, match="needs all of subject="):
        subjects_by_conditions(long, subject="driver_id")
    nan = TEXTBOOK.astype(float).copy()
    nan.iloc[1, 2] = np.nan
    with pytest.raises(DataFormatError, match="subject 's2' has no value for condition 'C'"):
        repeated_measures_anova(nan)


def test_friedman_needs_three_conditions():
    with pytest.raises(DataFormatError, match="at least 3 conditions, got 2"):
        friedman_with_posthoc(TEXTBOOK[["A", "B"]])
