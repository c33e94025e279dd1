"""Is a driver's share of affected cases more than chance? A permutation null and the FDR.

A non-responder's log passes the affected test in some cases by chance (the lane wander
resembles the leader's offset now and then), so pc_a alone cannot say whether a driver
responds. :func:`permutation_test` compares the observed pc_a with pc_a computed against
the leader signals of *other* cases: the test's verdicts for every (ego case i, leader
case j) pair (:func:`personalization.similarity.cross_case_verdicts`) are computed once,
and each of ``B`` seeded random derangements ``pi`` (no case keeps its own leader) gives
one null share ``mean_i V[i, pi(i)]``; the one-sided p-value is
``(1 + #(null >= observed)) / (B + 1)``. :func:`benjamini_hochberg` turns the p-values of
a population into q-values (Benjamini & Hochberg 1995); a driver is a *responder* when
its q-value is at most the FDR level. Rules and measured figures: ``docs/personalization.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from hwp_env.checks import check_scalar, check_scalars
from hwp_env.errors import ConfigError

__all__ = [
    "DEFAULT_FDR_Q",
    "DEFAULT_N_PERMUTATIONS",
    "PermutationTest",
    "benjamini_hochberg",
    "permutation_test",
    "random_derangements",
]

#: Permutations of the null distribution (p-values down to 1/1000).
DEFAULT_N_PERMUTATIONS = 999
#: False discovery rate of the responder decision across the drivers of a population.
DEFAULT_FDR_Q = 0.05


@dataclass(frozen=True, eq=False)
class PermutationTest:
    """One driver's affected share against its permutation null.

    Attributes:
        observed_pc_a: The observed share of affected cases [%].
        null_pc_a: The share under each permutation [%], shape (n_permutations,).
        p_value: One-sided, ``(1 + #(null >= observed)) / (B + 1)``.
        n_cases: Cases (size of the verdict matrix).
        p_floor: The p-value the driver would get if affected in every case, with the same
            null (derangements never use the diagonal): ``(1 + #(null = 100 %)) / (B + 1)``.
            Above the FDR level the test cannot find this driver a responder at all (too
            few cases, or leader signals too alike, e.g. 4 cases on 2 sides give >= 1/9).
    """

    observed_pc_a: float
    null_pc_a: np.ndarray
    p_value: float
    n_cases: int
    p_floor: float = math.nan

    @property
    def n_permutations(self) -> int:
        """Permutations drawn (B)."""
        return int(self.null_pc_a.shape[0])

    @property
    def null_mean_pc_a(self) -> float:
        """Mean of the null shares [%]."""
        return float(self.null_pc_a.mean())

    @property
    def null_q95_pc_a(self) -> float:
        """95th percentile of the null shares [%] (the 5 % critical value)."""
        return float(np.quantile(self.null_pc_a, 0.95))


def random_derangements(n: int, size: int, random_state: int | np.random.Generator | None = None
                        ) -> np.ndarray:
    """Uniform random derangements of ``range(n)`` (permutations without a fixed point).

    Drawn by rejection from uniform permutations (about 1 in e is accepted), so each is
    uniform over the derangements.

    Args:
        n: Size, >= 2 (no derangement of 0 or 1 element exists).
        size: Number of derangements, >= 1.
        random_state: Seed or generator (``numpy.random.default_rng``).

    Returns:
        Integer array of shape (size, n); row ``b`` maps case ``i`` to ``row[i] != i``.

    Raises:
        ConfigError: ``n`` < 2 or ``size`` < 1.
    """
    check_scalar(n, "n", min_val=2, integer=True, unit="(a derangement needs 2 or more cases)")
    check_scalar(size, "size", min_val=1, integer=True)
    rng = np.random.default_rng(random_state)
    identity = np.arange(n)
    found: list[np.ndarray] = []
    count = 0
    while count < size:
        batch = rng.permuted(np.tile(identity, (3 * (size - count) + 8, 1)), axis=1)
        batch = batch[~np.any(batch == identity, axis=1)]
        found.append(batch)
        count += batch.shape[0]
    return np.concatenate(found)[:size]


def permutation_test(verdicts: ArrayLike, n_permutations: int = DEFAULT_N_PERMUTATIONS, *,
                     random_state: int | np.random.Generator | None = None) -> PermutationTest:
    """The permutation null of pc_a from a verdict matrix.

    Args:
        verdicts: ``V[i, j]`` = is ego case ``i`` affected against the leader of case ``j``;
            square, bool, at least 2 cases. The diagonal is the observed verdicts.
        n_permutations: Derangements drawn (B), >= 1; 999 or more for p-values at 0.001.
        random_state: Seed or generator of the derangements.

    Returns:
        The observed share, the null shares and the p-value.

    Raises:
        ConfigError: ``verdicts`` is not a square matrix of at least 2 x 2, or B < 1.
    """
    matrix = np.asarray(verdicts)
    if matrix.ndim != 2 or matrix.shape[0] != matrix.shape[1] or matrix.shape[0] < 2:
        raise ConfigError(
            f"verdicts must be a square matrix of at least 2 x 2 cases, got shape {matrix.shape}"
        )
    matrix = matrix.astype(bool)
    n = matrix.shape[0]
    check_scalar(n_permutations, "n_permutations", min_val=1, integer=True)
    perms = random_derangements(n, int(n_permutations), random_state)
    # Counts are integers, so ">=" is exact (no rounding of percentages).
    observed = int(np.trace(matrix))
    null = matrix[np.arange(n)[None, :], perms].sum(axis=1)
    p_value = (1.0 + float(np.count_nonzero(null >= observed))) / (n_permutations + 1.0)
    p_floor = (1.0 + float(np.count_nonzero(null >= n))) / (n_permutations + 1.0)
    return PermutationTest(
        observed_pc_a=100.0 * observed / n,
        null_pc_a=100.0 * null / n,
        p_value=p_value,
        n_cases=n,
        p_floor=p_floor,
    )


def benjamini_hochberg(p_values: ArrayLike, q: float = DEFAULT_FDR_Q
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Benjamini-Hochberg q-values and the discoveries at false discovery rate ``q``.

    ``q_(i) = min_{k >= i} m p_(k) / k`` (capped at 1) over the ``m`` finite p-values in
    increasing order. The discoveries are the step-up rule's: the ``i`` smallest p-values
    for the largest ``i`` with ``p_(i) <= i q / m`` (the tests with q-value <= ``q``). NaN
    p-values (tests not performed) get a NaN q-value, are no discovery and do not count
    in ``m``.

    Args:
        p_values: P-values in [0, 1] (or NaN), shape (m,).
        q: False discovery rate, in (0, 1).

    Returns:
        (q-values, discoveries), both of shape (m,).

    Raises:
        ConfigError: A p-value outside [0, 1], or ``q`` outside (0, 1).
    """
    p = np.asarray(p_values, dtype=float).reshape(-1)
    check_scalar(q, "q", min_val=0.0, max_val=1.0, include_boundaries="neither")
    finite = ~np.isnan(p)
    check_scalars(p[finite], "p_values", min_val=0.0, max_val=1.0)
    q_values = np.full(p.shape, math.nan)
    discoveries = np.zeros(p.shape, dtype=bool)
    m = int(finite.sum())
    if m:
        index = np.nonzero(finite)[0]
        order = np.argsort(p[index], kind="stable")
        ranks = np.arange(1, m + 1)
        ordered = p[index][order]
        scaled = ordered * m / ranks
        q_values[index[order]] = np.minimum(np.minimum.accumulate(scaled[::-1])[::-1], 1.0)
        # The step-up rule itself (p_(i) m <= i q, no division), so that rounding in the
        # q-values cannot move a p-value that sits exactly on its threshold.
        passed = np.nonzero(ordered * m <= ranks * q)[0]
        if passed.size:
            discoveries[index[order[: passed[-1] + 1]]] = True
    return q_values, discoveries
