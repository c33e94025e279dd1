"""Across-algorithm statistics for the validation experiment (paper sections 4.2, 4.3).

The paper compares its three algorithms (P, C1, C2) with a one-way ANOVA
(:func:`one_way_anova`, ``scipy.stats.f_oneway``). Every driver tries all three, so the
groups are not independent; :func:`repeated_measures_anova` (subjects x conditions) and
:func:`friedman_with_posthoc` (rank-based, with Holm-corrected paired Wilcoxon tests)
are the tests that respect that design. :func:`compare_conditions` runs all of them on
one long table; :func:`paired_comparison` tests one treatment against one comparator for the held-out
validation (sign-flip test, BCa intervals, a four-way verdict with an equivalence margin), and
:func:`retest_reliability` the test-retest ICC of a fitted parameter.
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
import scipy.stats

from hwp_env.checks import check_scalar
from hwp_env.errors import DataFormatError

__all__ = [
    "ConditionComparison",
    "FriedmanResult",
    "OneWayAnova",
    "PairedComparison",
    "Reliability",
    "VERDICTS",
    "bca_interval",
    "paired_verdict",
    "sign_flip_p",
    "retest_reliability",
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


#: The four verdicts of a paired comparison of a lower-is-better endpoint (docs/validation.md).
VERDICTS = ("helps", "equivalent", "harms", "inconclusive")
#: Above this many non-zero differences the sign-flip test samples sign vectors instead of
#: enumerating all ``2**m``.
EXACT_SIGN_FLIP_MAX = 20


@dataclass(frozen=True)
class PairedComparison:
    """A treatment against one comparator on the same subjects (``difference = a - b``).

    Attributes:
        a, b: the two conditions.
        n: subjects with a finite value in both (every test and interval uses these).
        n_tied: of them, subjects with no difference.
        mean_a, mean_b: the conditions' means over those subjects.
        mean_difference: the estimate, mean of ``a - b`` (negative: ``a`` lower).
        ci_low, ci_high: BCa bootstrap 95 % interval of the mean difference.
        ci90_low, ci90_high: BCa bootstrap 90 % interval (the equivalence test's).
        p: two-sided sign-flip permutation p-value of the mean difference.
        p_method: ``"exact"`` (all sign vectors) or ``"monte-carlo"``.
        rank_biserial: matched-pairs rank-biserial correlation in [-1, 1] (-1: ``a`` lower
            for every non-tied subject).
        a_lower_share: share of subjects for whom ``a`` is strictly lower.
        smallest_effect: the smallest difference of interest (``None``: no equivalence test).
        verdict: one of :data:`VERDICTS` for a lower-is-better measure (:func:`paired_verdict`).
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
    ci90_low: float
    ci90_high: float
    p: float
    p_method: str
    rank_biserial: float
    a_lower_share: float
    smallest_effect: float | None
    verdict: str

    @property
    def a_better(self) -> bool:
        """``a`` significantly lower (the verdict ``helps``)."""
        return self.verdict == "helps"


def sign_flip_p(differences: Sequence[float], *, n_samples: int = 100_000, random_state: int = 0) -> tuple[float, str]:
    """Two-sided sign-flip permutation p-value of the mean of paired differences.

    Under the null that each difference is symmetric about 0, every sign vector is
    equally likely; p is the share of them whose sum is at least as far from 0 as the
    observed one. Exact over all ``2**m`` vectors for ``m <= EXACT_SIGN_FLIP_MAX`` non-zero
    differences (zeros do not change the sum), else ``n_samples`` seeded vectors with
    the ``(1 + hits) / (1 + n_samples)`` estimate.

    Returns:
        ``(p, "exact" | "monte-carlo")``; ``(1.0, "exact")`` when every difference is 0.
    """
    d = np.asarray(differences, dtype=float)
    d = d[d != 0.0]
    observed = abs(float(d.sum()))
    tolerance = 1e-9 * max(1.0, float(np.abs(d).sum()))
    if d.size <= EXACT_SIGN_FLIP_MAX:
        sums = np.zeros(1)
        for value in d:  # the sums of all sign vectors, doubling per difference
            sums = np.concatenate((sums + value, sums - value))
        return float(np.mean(np.abs(sums) >= observed - tolerance)), "exact"
    rng = np.random.default_rng(random_state)
    hits, done = 0, 0
    while done < n_samples:
        size = min(10_000, n_samples - done)
        signs = rng.integers(0, 2, size=(size, d.size), dtype=np.int8) * 2 - 1
        hits += int(np.sum(np.abs(signs @ d) >= observed - tolerance))
        done += size
    return (1.0 + hits) / (1.0 + n_samples), "monte-carlo"


def bca_interval(values: Sequence[float], confidence: float, *, n_boot: int = 10_000,
                 random_state: int = 0) -> tuple[float, float]:
    """Bias-corrected and accelerated bootstrap interval of the mean (``scipy.stats.bootstrap``).

    Resamples subjects ``n_boot`` times (seeded). All values equal: the interval is that
    value; where BCa is undefined (e.g. two values) the percentile interval is returned.
    """
    x = np.asarray(values, dtype=float)
    if np.ptp(x) == 0.0:
        return float(x[0]), float(x[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for method in ("BCa", "percentile"):
            result = scipy.stats.bootstrap((x,), np.mean, confidence_level=confidence, n_resamples=n_boot,
                                           method=method, random_state=np.random.default_rng(random_state))
            low, high = float(result.confidence_interval.low), float(result.confidence_interval.high)
            if np.isfinite(low) and np.isfinite(high):
                return low, high
    return math.nan, math.nan


def paired_verdict(p: float, ci95: tuple[float, float], ci90: tuple[float, float],
                   smallest_effect: float | None, alpha: float = 0.05) -> str:
    """The verdict on a lower-is-better measure from the tests of ``a - b``.

    ``equivalent`` when the 90 % interval lies inside ``(-smallest_effect, +smallest_effect)``
    (two one-sided tests at 5 %, TOST); otherwise ``helps`` when p < ``alpha`` and the 95 %
    interval lies below 0, ``harms`` when p < ``alpha`` and it lies above 0, else
    ``inconclusive`` (too few subjects, or too much spread, to decide). A difference
    smaller than the smallest effect of interest is ``equivalent`` even when significant.
    """
    if smallest_effect is not None and -smallest_effect < ci90[0] and ci90[1] < smallest_effect:
        return "equivalent"
    if p < alpha and ci95[1] < 0.0:
        return "helps"
    if p < alpha and ci95[0] > 0.0:
        return "harms"
    return "inconclusive"


def paired_comparison(a: Sequence[float], b: Sequence[float], *, names: tuple[str, str] = ("a", "b"),
                      smallest_effect: float | None = None, alpha: float = 0.05, n_boot: int = 10_000,
                      random_state: int = 0) -> PairedComparison:
    """``a`` against ``b`` on the same subjects: sign-flip test, BCa intervals, effect size, verdict.

    Pairs with a non-finite value are dropped; the test, the intervals and the effect size
    use the same remaining subjects. Seeded by ``random_state``.

    Raises:
        DataFormatError: the two sequences differ in length or fewer than 2 pairs remain.
        ConfigError: ``smallest_effect`` is not a positive number.
    """
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise DataFormatError(f"paired values must be two sequences of one length, got {x.shape} and {y.shape}")
    if smallest_effect is not None:
        smallest_effect = check_scalar(smallest_effect, "smallest_effect", min_val=0.0,
                                       include_boundaries="neither")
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
    else:
        rank_biserial = 0.0
    p, method = sign_flip_p(d, random_state=random_state)
    ci95 = bca_interval(d, 0.95, n_boot=n_boot, random_state=random_state)
    ci90 = bca_interval(d, 0.90, n_boot=n_boot, random_state=random_state)
    return PairedComparison(a=names[0], b=names[1], n=int(d.size), n_tied=int(d.size - nonzero.size),
                            mean_a=float(x.mean()), mean_b=float(y.mean()), mean_difference=float(d.mean()),
                            ci_low=ci95[0], ci_high=ci95[1], ci90_low=ci90[0], ci90_high=ci90[1], p=p,
                            p_method=method, rank_biserial=rank_biserial, a_lower_share=float((d < 0).mean()),
                            smallest_effect=smallest_effect,
                            verdict=paired_verdict(p, ci95, ci90, smallest_effect, alpha))


@dataclass(frozen=True)
class Reliability:
    """Test-retest agreement of one parameter measured twice per subject.

    Attributes:
        n: subjects with both values.
        icc: ICC(A,1), two-way random effects, absolute agreement, single measurement
            (McGraw and Wong 1996; Shrout and Fleiss' ICC(2,1)).
        ci_low, ci_high: percentile bootstrap 95 % interval of the ICC over subjects.
        between_sd: standard deviation of the subjects' mean values (the spread a
            personalization can exploit).
        within_sd: standard deviation of a single measurement around the subject's mean,
            ``sqrt(MSE)`` of the two-way model (how far a repeat moves).
    """

    n: int
    icc: float
    ci_low: float
    ci_high: float
    between_sd: float
    within_sd: float


def _icc_a1(y: np.ndarray) -> tuple[float, float]:
    n, k = y.shape
    grand = y.mean()
    ss_rows = k * np.sum((y.mean(axis=1) - grand) ** 2)
    ss_cols = n * np.sum((y.mean(axis=0) - grand) ** 2)
    ss_error = np.sum((y - grand) ** 2) - ss_rows - ss_cols
    ms_rows, ms_cols = ss_rows / (n - 1), ss_cols / (k - 1)
    ms_error = ss_error / ((n - 1) * (k - 1))
    denominator = ms_rows + (k - 1) * ms_error + k * (ms_cols - ms_error) / n
    icc = (ms_rows - ms_error) / denominator if denominator > 0 else math.nan
    return float(icc), float(np.sqrt(max(ms_error, 0.0)))


def retest_reliability(first: Sequence[float], second: Sequence[float], *, n_boot: int = 2_000,
                            random_state: int = 0) -> Reliability:
    """ICC(A,1) of a parameter fitted on two sessions of the same subjects, with its spread.

    Subjects with a non-finite value in either session are dropped. Fewer than 3
    subjects, or no variation at all: NaN ICC.
    """
    y = np.column_stack([np.asarray(first, dtype=float), np.asarray(second, dtype=float)])
    y = y[np.isfinite(y).all(axis=1)]
    n = int(y.shape[0])
    if n < 3 or np.ptp(y) == 0.0:
        return Reliability(n, math.nan, math.nan, math.nan, float(np.std(y.mean(axis=1), ddof=1)) if n > 1
                           else math.nan, math.nan)
    icc, within = _icc_a1(y)
    rng = np.random.default_rng(random_state)
    boots = [_icc_a1(y[rng.integers(0, n, n)])[0] for _ in range(n_boot)]
    low, high = np.nanpercentile(boots, [2.5, 97.5])
    return Reliability(n, icc, float(low), float(high), float(np.std(y.mean(axis=1), ddof=1)), within)
