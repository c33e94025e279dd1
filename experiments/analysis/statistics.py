"""Across-algorithm statistics for the validation experiment (paper sections 4.2, 4.3).

The paper compares its three algorithms (P, C1, C2) with a one-way ANOVA
(:func:`one_way_anova`, ``scipy.stats.f_oneway``). Every driver tries all three, so the
groups are not independent; :func:`repeated_measures_anova` (subjects x conditions) and
:func:`friedman_with_posthoc` (rank-based, with Holm-corrected paired Wilcoxon tests)
are the tests that respect that design. :func:`compare_conditions` runs all of them on
one long table; :func:`paired_comparison` tests one treatment against one comparator
(Wilcoxon, effect size, bootstrap interval) for the held-out validation.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
import scipy.stats

from hwp_env.errors import DataFormatError

__all__ = [
    "ConditionComparison",
    "FriedmanResult",
    "OneWayAnova",
    "PairedComparison",
    "PairwiseTest",
    "RepeatedMeasuresAnova",
    "compare_conditions",
    "friedman_with_posthoc",
    "holm_adjust",
    "one_way_anova",
    "paired_comparison",
    "repeated_measures_anova",
    "subjects_by_conditions",
]


@dataclass(frozen=True)
class OneWayAnova:
    """One-way ANOVA between independent groups.

    Attributes:
        f: F statistic.
        p: p-value.
        df: (between, within) degrees of freedom.
        means: mean per group, in input order.
        n: number of observations per group.
    """

    f: float
    p: float
    df: tuple[int, int]
    means: dict[str, float]
    n: dict[str, int]


@dataclass(frozen=True)
class RepeatedMeasuresAnova:
    """One-way repeated-measures ANOVA (every subject measured in every condition).

    Attributes:
        f: ``MS_conditions / MS_error``.
        p: p-value of ``f`` under F(df).
        df: ``(k - 1, (k - 1)(n - 1))`` for k conditions and n subjects.
        means: mean per condition.
        n_subjects: n.
        ss_conditions, ss_subjects, ss_error: sums of squares.
    """

    f: float
    p: float
    df: tuple[int, int]
    means: dict[str, float]
    n_subjects: int
    ss_conditions: float
    ss_subjects: float
    ss_error: float


@dataclass(frozen=True)
class PairwiseTest:
    """A paired two-sided Wilcoxon signed-rank test between conditions ``a`` and ``b``."""

    a: str
    b: str
    statistic: float
    p: float
    p_holm: float


@dataclass(frozen=True)
class FriedmanResult:
    """Friedman test with pairwise Wilcoxon post-hoc tests (Holm-adjusted).

    Attributes:
        chi2: Friedman chi-square statistic.
        p: its p-value (chi-square with ``df = k - 1``).
        df: k - 1.
        n_subjects: number of subjects.
        posthoc: one :class:`PairwiseTest` per pair of conditions.
    """

    chi2: float
    p: float
    df: int
    n_subjects: int
    posthoc: tuple[PairwiseTest, ...]


@dataclass(frozen=True)
class ConditionComparison:
    """Everything :func:`compare_conditions` computes for one measure."""

    means: dict[str, float]
    one_way: OneWayAnova
    repeated: RepeatedMeasuresAnova
    friedman: FriedmanResult | None  # None with only two conditions


def _finite_values(name: str, values: Sequence[float]) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=float).ravel()
    except (TypeError, ValueError):
        raise DataFormatError(f"group {name!r} must contain numbers") from None
    if arr.size == 0:
        raise DataFormatError(f"group {name!r} is empty; every group needs observations")
    if not np.isfinite(arr).all():
        raise DataFormatError(
            f"group {name!r} contains NaN or inf; drop or impute missing values first"
        )
    return arr


def one_way_anova(groups: Mapping[str, Sequence[float]]) -> OneWayAnova:
    """The paper's one-way ANOVA across groups (``scipy.stats.f_oneway``).

    Args:
        groups: observations per group, e.g. ``{"P": [...], "C1": [...], "C2": [...]}``.

    Raises:
        DataFormatError: fewer than 2 groups, an empty group, NaN/inf values, or no
            within-group degrees of freedom.
    """
    if len(groups) < 2:
        raise DataFormatError(
            f"ANOVA needs at least 2 groups, got {len(groups)}; pass one entry per algorithm"
        )
    data = {str(k): _finite_values(str(k), v) for k, v in groups.items()}
    n_total = sum(a.size for a in data.values())
    if n_total <= len(data):
        raise DataFormatError(
            "ANOVA needs more observations than groups; give some group at least 2 values"
        )
    res = scipy.stats.f_oneway(*data.values())
    return OneWayAnova(
        f=float(res.statistic),
        p=float(res.pvalue),
        df=(len(data) - 1, n_total - len(data)),
        means={k: float(a.mean()) for k, a in data.items()},
        n={k: int(a.size) for k, a in data.items()},
    )


def subjects_by_conditions(
    table: pd.DataFrame,
    *,
    subject: str | None = None,
    condition: str | None = None,
    value: str | None = None,
) -> pd.DataFrame:
    """A complete subjects x conditions table from a wide or long table.

    Args:
        table: either wide (index = subjects, one column per condition; leave the column
            names ``None``) or long (one row per subject and condition; give ``subject``,
            ``condition`` and ``value``).

    Raises:
        DataFormatError: missing columns, duplicate subject/condition pairs, missing
            cells (an unbalanced design), NaN/inf, fewer than 2 conditions or subjects.
    """
    long_args = (subject, condition, value)
    if any(a is not None for a in long_args):
        if any(a is None for a in long_args):
            raise DataFormatError("a long table needs all of subject=, condition= and value=")
        missing = [c for c in long_args if c not in table.columns]
        if missing:
            raise DataFormatError(
                f"table has no column {missing[0]!r}; columns are {list(table.columns)}"
            )
        dup = table.duplicated(subset=[subject, condition], keep=False)
        if dup.any():
            row = table[dup].iloc[0]
            raise DataFormatError(
                f"subject {row[subject]!r} has more than one value for condition "
                f"{row[condition]!r}; aggregate to one value per subject and condition first"
            )
        conditions = list(pd.unique(table[condition]))
        wide = table.pivot(index=subject, columns=condition, values=value)[conditions]
    else:
        wide = table
    try:
        wide = wide.astype(float)
    except (TypeError, ValueError):
        raise DataFormatError("every cell of the subjects x conditions table must be a number") from None
    if wide.shape[1] < 2:
        raise DataFormatError(
            f"need at least 2 conditions, got {wide.shape[1]}; one column per algorithm"
        )
    if wide.shape[0] < 2:
        raise DataFormatError(f"need at least 2 subjects, got {wide.shape[0]}")
    values = wide.to_numpy()
    if np.isinf(values).any():
        raise DataFormatError("the subjects x conditions table contains inf")
    if np.isnan(values).any():
        i, j = np.argwhere(np.isnan(values))[0]
        raise DataFormatError(
            f"unbalanced design: subject {wide.index[i]!r} has no value for condition "
            f"{wide.columns[j]!r}; repeated-measures tests need every subject in every "
            "condition (drop incomplete subjects)"
        )
    wide.columns = [str(c) for c in wide.columns]
    return wide


def repeated_measures_anova(
    table: pd.DataFrame,
    *,
    subject: str | None = None,
    condition: str | None = None,
    value: str | None = None,
) -> RepeatedMeasuresAnova:
    """One-way repeated-measures ANOVA in closed form.

    With ``y[i, j]`` for subject i of n and condition j of k, grand mean ``G``:
    ``SS_cond = n * sum_j (mean_j - G)^2``, ``SS_subj = k * sum_i (mean_i - G)^2``,
    ``SS_error = SS_total - SS_cond - SS_subj``, and
    ``F = (SS_cond / (k - 1)) / (SS_error / ((k - 1)(n - 1)))``. No sphericity
    correction is applied (with k = 3 check it, or rely on the Friedman test).

    Args:
        table: wide or long table, see :func:`subjects_by_conditions`.

    Raises:
        DataFormatError: see :func:`subjects_by_conditions`.
    """
    wide = subjects_by_conditions(table, subject=subject, condition=condition, value=value)
    y = wide.to_numpy()
    n, k = y.shape
    grand = y.mean()
    ss_total = float(((y - grand) ** 2).sum())
    ss_cond = float(n * ((y.mean(axis=0) - grand) ** 2).sum())
    ss_subj = float(k * ((y.mean(axis=1) - grand) ** 2).sum())
    ss_error = max(ss_total - ss_cond - ss_subj, 0.0)
    df_cond, df_error = k - 1, (k - 1) * (n - 1)
    ms_cond, ms_error = ss_cond / df_cond, ss_error / df_error
    if ms_error > 1e-12 * max(ss_total, 1e-300):
        f = ms_cond / ms_error
        p = float(scipy.stats.f.sf(f, df_cond, df_error))
    elif ss_cond > 0:  # every subject shifts by exactly the same amounts
        f, p = float("inf"), 0.0
    else:
        f, p = float("nan"), float("nan")
    return RepeatedMeasuresAnova(
        f=float(f),
        p=p,
        df=(df_cond, df_error),
        means={c: float(m) for c, m in zip(wide.columns, y.mean(axis=0))},
        n_subjects=n,
        ss_conditions=ss_cond,
        ss_subjects=ss_subj,
        ss_error=ss_error,
    )


def holm_adjust(p_values: Sequence[float]) -> np.ndarray:
    """Holm (1979) step-down adjusted p-values, in the input order."""
    p = np.asarray(p_values, dtype=float)
    m = p.size
    order = np.argsort(p)
    adjusted = np.minimum(1.0, (m - np.arange(m)) * p[order])
    adjusted = np.maximum.accumulate(adjusted)
    out = np.empty(m)
    out[order] = adjusted
    return out


def friedman_with_posthoc(
    table: pd.DataFrame,
    *,
    subject: str | None = None,
    condition: str | None = None,
    value: str | None = None,
) -> FriedmanResult:
    """Friedman test across conditions, then paired Wilcoxon tests with Holm correction.

    Args:
        table: wide or long table, see :func:`subjects_by_conditions`; at least 3
            conditions (``scipy.stats.friedmanchisquare``).

    Raises:
        DataFormatError: fewer than 3 conditions, or see :func:`subjects_by_conditions`.
    """
    wide = subjects_by_conditions(table, subject=subject, condition=condition, value=value)
    if wide.shape[1] < 3:
        raise DataFormatError(
            f"the Friedman test needs at least 3 conditions, got {wide.shape[1]}; "
            "for 2 use a paired Wilcoxon test"
        )
    res = scipy.stats.friedmanchisquare(*(wide[c].to_numpy() for c in wide.columns))
    pairs = list(itertools.combinations(wide.columns, 2))
    stats, ps = [], []
    for a, b in pairs:
        diff = wide[a].to_numpy() - wide[b].to_numpy()
        if np.all(diff == 0):  # identical conditions: no evidence of a difference
            stats.append(0.0)
            ps.append(1.0)
            continue
        w = scipy.stats.wilcoxon(wide[a].to_numpy(), wide[b].to_numpy())
        stats.append(float(w.statistic))
        ps.append(float(w.pvalue))
    holm = holm_adjust(ps)
    return FriedmanResult(
        chi2=float(res.statistic),
        p=float(res.pvalue),
        df=wide.shape[1] - 1,
        n_subjects=wide.shape[0],
        posthoc=tuple(
            PairwiseTest(a=a, b=b, statistic=s, p=p, p_holm=float(h))
            for (a, b), s, p, h in zip(pairs, stats, ps, holm)
        ),
    )


def compare_conditions(
    table: pd.DataFrame, *, subject: str, condition: str, value: str
) -> ConditionComparison:
    """Means, one-way ANOVA, repeated-measures ANOVA and Friedman for one measure.

    Args:
        table: long table with one row per subject and condition.
        subject: column of subject ids (drivers).
        condition: column of condition names (algorithms).
        value: column of the measure.
    """
    wide = subjects_by_conditions(table, subject=subject, condition=condition, value=value)
    one_way = one_way_anova({c: wide[c].to_numpy() for c in wide.columns})
    repeated = repeated_measures_anova(wide)
    friedman = friedman_with_posthoc(wide) if wide.shape[1] >= 3 else None
    return ConditionComparison(
        means=dict(one_way.means), one_way=one_way, repeated=repeated, friedman=friedman
    )


@dataclass(frozen=True)
class PairedComparison:
    """A treatment against one comparator on the same subjects (``difference = a - b``).

    Attributes:
        a, b: the two conditions.
        n: subjects with a finite value in both.
        n_tied: of them, subjects with no difference (the Wilcoxon test drops them).
        mean_a, mean_b: the conditions' means over those subjects.
        mean_difference: mean of ``a - b`` (negative: ``a`` lower).
        ci_low, ci_high: percentile bootstrap 95 % interval of the mean difference.
        wilcoxon_p: two-sided Wilcoxon signed-rank p-value (1 when every pair ties).
        rank_biserial: matched-pairs rank-biserial correlation in [-1, 1]: (sum of ranks of
            positive differences - sum of negative ones) / total; -1 means ``a`` is lower for
            every non-tied subject.
        a_lower_share: share of subjects for whom ``a`` is strictly lower.
    """

    a: str
    b: str
    n: int
    n_tied: int
    mean_a: float
    mean_b: float
    mean_difference: float
    ci_low: float
    ci_high: float
    wilcoxon_p: float
    rank_biserial: float
    a_lower_share: float

    @property
    def a_better(self) -> bool:
        """``a`` significantly lower (p < 0.05 and the whole interval below 0)."""
        return self.wilcoxon_p < 0.05 and self.ci_high < 0.0


def paired_comparison(a: Sequence[float], b: Sequence[float], *, names: tuple[str, str] = ("a", "b"),
                      n_boot: int = 10_000, random_state: int = 0) -> PairedComparison:
    """Wilcoxon signed-rank test, rank-biserial effect size and a bootstrap interval of ``a - b``.

    Pairs with a non-finite value are dropped. The bootstrap resamples subjects
    (``n_boot`` times, seeded by ``random_state``).

    Raises:
        DataFormatError: the two sequences differ in length or fewer than 2 pairs remain.
    """
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise DataFormatError(f"paired values must be two sequences of one length, got {x.shape} and {y.shape}")
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    if x.size < 2:
        raise DataFormatError(f"a paired comparison of {names[0]} and {names[1]} needs at least 2 subjects "
                              f"with both values, got {x.size}")
    d = x - y
    nonzero = d[d != 0.0]
    if nonzero.size:
        ranks = scipy.stats.rankdata(np.abs(nonzero))
        r_plus, r_minus = ranks[nonzero > 0].sum(), ranks[nonzero < 0].sum()
        rank_biserial = float((r_plus - r_minus) / (r_plus + r_minus))
        p = float(scipy.stats.wilcoxon(nonzero).pvalue)
    else:
        rank_biserial, p = 0.0, 1.0
    rng = np.random.default_rng(random_state)
    boot = d[rng.integers(0, d.size, size=(n_boot, d.size))].mean(axis=1)
    low, high = np.percentile(boot, [2.5, 97.5])
    return PairedComparison(a=names[0], b=names[1], n=int(d.size), n_tied=int(d.size - nonzero.size),
                            mean_a=float(x.mean()), mean_b=float(y.mean()), mean_difference=float(d.mean()),
                            ci_low=float(low), ci_high=float(high), wilcoxon_p=p, rank_biserial=rank_biserial,
                            a_lower_share=float((d < 0).mean()))
