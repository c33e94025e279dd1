"""The permutation null of pc_a (closed form on constructed verdict matrices) and BH."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import stats

from hwp_env.errors import ConfigError
from personalization.significance import benjamini_hochberg, permutation_test, random_derangements

B = 999


def all_derangements(n):
    return [p for p in itertools.permutations(range(n)) if all(p[i] != i for i in range(n))]


def test_random_derangements_have_no_fixed_point_and_are_uniform():
    perms = random_derangements(4, 9000, random_state=0)
    assert perms.shape == (9000, 4)
    assert not np.any(perms == np.arange(4))
    assert all(sorted(row) == [0, 1, 2, 3] for row in perms[:50])
    counts = {}
    for row in map(tuple, perms):
        counts[row] = counts.get(row, 0) + 1
    assert set(counts) == set(all_derangements(4))  # all 9, each about 1000 times
    assert stats.chisquare(list(counts.values())).pvalue > 0.001
    np.testing.assert_array_equal(perms, random_derangements(4, 9000, random_state=0))


def test_the_only_derangement_of_two_cases_is_the_swap():
    np.testing.assert_array_equal(random_derangements(2, 3, random_state=1), [[1, 0]] * 3)


def test_a_driver_affected_only_by_its_own_leader_has_the_smallest_p_value():
    result = permutation_test(np.eye(20, dtype=bool), B, random_state=0)
    assert result.observed_pc_a == 100.0
    assert np.all(result.null_pc_a == 0.0)
    assert result.p_value == pytest.approx(1 / (B + 1))
    assert result.n_permutations == B and result.n_cases == 20


@pytest.mark.parametrize("seed", range(3))
def test_verdicts_that_ignore_the_pairing_give_p_one(seed):
    """V[i, j] = a_j (the leader decides) or b_i (the ego decides): every null share is
    the observed one, because a permutation only reorders the same terms."""
    rng = np.random.default_rng(seed)
    by_leader = np.tile(rng.random(20) < 0.4, (20, 1))
    by_ego = by_leader.T.copy()
    for matrix in (by_leader, by_ego):
        result = permutation_test(matrix, B, random_state=seed)
        assert np.all(result.null_pc_a == result.observed_pc_a)
        assert result.p_value == 1.0


def test_one_column_of_ones_gives_a_null_of_exactly_one_case():
    # Diagonal true and every ego case affected against leader 0: a derangement sends
    # exactly one ego case (pi^-1(0) != 0) to leader 0, so each null count is 1.
    matrix = np.eye(10, dtype=bool)
    matrix[:, 0] = True
    result = permutation_test(matrix, B, random_state=2)
    np.testing.assert_array_equal(result.null_pc_a, np.full(B, 10.0))
    assert result.p_value == pytest.approx(1 / (B + 1))
    none_observed = matrix & ~np.eye(10, dtype=bool)
    assert permutation_test(none_observed, B, random_state=2).p_value == 1.0


def test_p_value_matches_the_exact_derangement_distribution():
    """On 5 cases the null can be enumerated: the Monte-Carlo p-value converges to it."""
    rng = np.random.default_rng(7)
    matrix = rng.random((5, 5)) < 0.5
    np.fill_diagonal(matrix, [True, True, True, False, True])
    observed = int(np.trace(matrix))
    exact = np.mean([sum(matrix[i, p[i]] for i in range(5)) >= observed for p in all_derangements(5)])
    n = 40_000
    result = permutation_test(matrix, n, random_state=3)
    expected = (1 + n * exact) / (n + 1)
    assert result.p_value == pytest.approx(expected, abs=4 * np.sqrt(exact * (1 - exact) / n))
    assert 0.0 < exact < 1.0


def test_permutation_test_is_seeded_and_rejects_bad_input():
    matrix = np.random.default_rng(0).random((8, 8)) < 0.5
    a = permutation_test(matrix, 200, random_state=5)
    b = permutation_test(matrix, 200, random_state=5)
    np.testing.assert_array_equal(a.null_pc_a, b.null_pc_a)
    with pytest.raises(ConfigError, match=r"square matrix of at least 2 x 2 cases, got shape \(1, 1\)"):
        permutation_test([[True]])
    with pytest.raises(ConfigError, match=r"got shape \(2, 3\)"):
        permutation_test(np.ones((2, 3), bool))
    with pytest.raises(ConfigError, match=r"n_permutations = 0 is out of range \[1, inf\)"):
        permutation_test(np.eye(3, dtype=bool), 0)


def test_benjamini_hochberg_against_a_hand_computed_example():
    # Sorted: 0.005, 0.01, 0.03, 0.04 (m = 4) -> m p / rank = 0.02, 0.02, 0.04, 0.04,
    # running minimum from the top leaves them as they are.
    q_values, found = benjamini_hochberg([0.01, 0.04, 0.03, 0.005], q=0.05)
    np.testing.assert_allclose(q_values, [0.02, 0.04, 0.04, 0.02])
    np.testing.assert_array_equal(found, [True, True, True, True])
    _, found = benjamini_hochberg([0.01, 0.04, 0.03, 0.005], q=0.03)
    np.testing.assert_array_equal(found, [True, False, False, True])
    # Step-up: the largest p-value sits exactly on its threshold 3 * 0.05 / 3 and passes,
    # and with it every smaller one, although 0.04 > 1 * 0.05 / 3.
    q_values, found = benjamini_hochberg([0.04, 0.045, 0.05], q=0.05)
    np.testing.assert_allclose(q_values, [0.05, 0.05, 0.05])
    assert found.all()
    np.testing.assert_allclose(benjamini_hochberg([0.9, 0.6])[0], [0.9, 0.9])


def test_benjamini_hochberg_equals_scipy_and_skips_nan():
    p = np.random.default_rng(1).random(30) ** 3
    np.testing.assert_allclose(benjamini_hochberg(p)[0], stats.false_discovery_control(p))
    q_values, found = benjamini_hochberg([0.001, np.nan, 0.02])
    np.testing.assert_allclose(q_values, [0.002, np.nan, 0.02])
    np.testing.assert_array_equal(found, [True, False, True])
    with pytest.raises(ConfigError, match=r"p_values = 1.5 is out of range \[0, 1\]"):
        benjamini_hochberg([0.1, 1.5])
    with pytest.raises(ConfigError, match=r"q = 0.0 is out of range \(0, 1\)"):
        benjamini_hochberg([0.1], q=0.0)


def test_p_floor_is_the_p_value_of_a_driver_affected_in_every_case():
    # 4 cases on two sides, a responder matches every leader on its own side: the one
    # derangement that keeps every case on its side (1 of 9) reaches 100 % as well.
    sides = np.array([1, -1, 1, -1])
    matrix = sides[:, None] == sides[None, :]
    result = permutation_test(matrix, B, random_state=0)
    assert result.observed_pc_a == 100.0 and result.p_value == result.p_floor
    assert result.p_floor == pytest.approx(1 / 9, abs=0.03)
    assert permutation_test(np.eye(20, dtype=bool), B, random_state=0).p_floor == pytest.approx(1 / (B + 1))
