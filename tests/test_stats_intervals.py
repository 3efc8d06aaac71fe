"""Intervals that hold at small n (issue 34 §2): Wilson, Newcombe's difference of two rates, the score interval and
permutation test for P(A > B), the paired comparison, and the rule that no zero-width interval decides anything.
Reference values are published ones where there are some (Newcombe 1998, Table II) and otherwise come from an
independent computation (a polynomial's roots, scipy's exact tests)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as ss

from otta_lib import stats as S


# -- Wilson -------------------------------------------------------------------------------------------------------


def test_wilson_interval_is_rate_s_interval_bit_for_bit():
    # one formula for one rate: the vectorised interval must not drift from the one the notebooks print
    for n in range(1, 31):
        for k in range(n + 1):
            r = S.rate([True] * k + [False] * (n - k), min_runs=1)
            assert S.wilson_interval(k, n) == (r["ci_low"], r["ci_high"])
    k = np.arange(11)
    low, high = S.wilson_interval(k, 10)
    assert [(a, b) for a, b in zip(low, high)] == [S.wilson_interval(int(i), 10) for i in k]


def test_wilson_interval_of_none_and_all_is_not_degenerate():
    # 0 of 29 is [0, 0.117], not [0, 0]; 5 of 5 is [0.57, 1], not [1, 1]
    assert S.wilson_interval(0, 29)[0] == 0.0
    assert S.wilson_interval(0, 29)[1] == pytest.approx(3.8415 / 32.8415, abs=1e-4)
    assert S.wilson_interval(5, 5)[0] == pytest.approx(0.5655, abs=1e-4)


# -- Newcombe's difference of two rates ----------------------------------------------------------------------------

# Newcombe (1998), "Interval estimation for the difference between independent proportions: comparison of eleven
# methods", Statistics in Medicine 17:873-890, Table II, method 10 (the hybrid score interval), examples (a), (b),
# (e)-(h). The last four are also closed forms: with no success on a side its Wilson bound is z^2 / (n + z^2).
NEWCOMBE_1998_TABLE_II = [
    ((56, 70, 48, 80), (0.0524, 0.3339)),
    ((9, 10, 3, 10), (0.1705, 0.8090)),
    ((0, 10, 0, 20), (-0.1611, 0.2775)),
    ((0, 10, 0, 10), (-0.2775, 0.2775)),
    ((10, 10, 0, 20), (0.6791, 1.0000)),
    ((10, 10, 0, 10), (0.6075, 1.0000)),
]


@pytest.mark.parametrize("counts, expected", NEWCOMBE_1998_TABLE_II, ids=lambda v: str(v))
def test_newcombe_difference_matches_newcombe_1998_table_ii(counts, expected):
    r = S.newcombe_difference(*counts)
    k1, n1, k2, n2 = counts
    assert r["estimate"] == pytest.approx(k1 / n1 - k2 / n2)
    assert (round(r["ci_low"], 4), round(r["ci_high"], 4)) == expected
    assert (r["n_x"], r["n_y"], r["successes_x"], r["successes_y"]) == (n1, n2, k1, k2)


def test_newcombe_difference_of_0_of_29_and_0_of_10_is_wide_not_zero_width():
    # the case: the bootstrap gives [0, 0] (every run scored 0); the data cannot tell
    r = S.newcombe_difference(0, 29, 0, 10)
    assert r["estimate"] == 0.0
    assert r["ci_low"] == pytest.approx(-0.28, abs=0.005) and r["ci_high"] == pytest.approx(0.12, abs=0.005)
    assert not S.excludes_null(r["ci_low"], r["ci_high"], 0.0)


def test_newcombe_difference_is_antisymmetric_and_vectorised():
    a, b = S.newcombe_difference(9, 10, 3, 10), S.newcombe_difference(3, 10, 9, 10)
    assert (a["ci_low"], a["ci_high"]) == pytest.approx((-b["ci_high"], -b["ci_low"]))
    k1, k2 = np.array([56, 9, 0]), np.array([48, 3, 0])
    v = S.newcombe_difference(k1, np.array([70, 10, 10]), k2, np.array([80, 10, 20]))
    assert isinstance(v["ci_low"], np.ndarray)
    assert np.round(v["ci_low"], 4).tolist() == [0.0524, 0.1705, -0.1611]


# -- P(A > B): Newcombe's score interval ----------------------------------------------------------------------------


def _quartic_roots(theta_hat, m, n, z=1.959963984540054):
    """The score equation of Newcombe (2006) method 5 cleared of its denominators, (t_hat - t)^2 m n (2-t)(1+t)
    = z^2 t (1-t) [(2-t)(1+t) + N ((1-t)(1+t) + t(2-t))] with N = (m+n)/2 - 1, solved as a polynomial: an
    independent route to the same bounds."""
    P = np.polynomial.Polynomial
    t = P([0, 1])
    big_n = (m + n) / 2 - 1
    lhs = (theta_hat - t) ** 2 * m * n * (2 - t) * (1 + t)
    rhs = z * z * t * (1 - t) * ((2 - t) * (1 + t) + big_n * ((1 - t) * (1 + t) + t * (2 - t)))
    roots = (lhs - rhs).roots()
    return sorted(r.real for r in roots if abs(r.imag) < 1e-9 and -1e-9 <= r.real <= 1 + 1e-9)


@pytest.mark.parametrize("x, y", [
    ([0.9, 0.8, 0.95], [0.1, 0.5, 0.3]),                 # separated: estimate 1
    ([0.9, 0.2, 0.95, 0.4, 0.7], [0.1, 0.5, 0.3, 0.6]),  # overlapping, unequal n
    ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]),             # all tied: 1/2
    ([0.1, 0.2], [0.5, 0.6, 0.7]),                       # estimate 0
])
def test_poi_score_interval_solves_newcombe_2006_method_5(x, y):
    r = S.poi_score_interval(x, y)
    theta = float(np.mean([(a > b) + 0.5 * (a == b) for a in x for b in y]))
    assert r["estimate"] == pytest.approx(theta) and (r["n_x"], r["n_y"]) == (len(x), len(y))
    # the nearest root on each side; at an estimate of 0 or 1 that end of the interval is 0 or 1 (where the
    # variance, and so the equation, vanishes trivially)
    roots = _quartic_roots(theta, len(x), len(y))
    below = [t for t in roots if t < theta - 1e-9] or [0.0]
    above = [t for t in roots if t > theta + 1e-9] or [1.0]
    assert r["ci_low"] == pytest.approx(max(below), abs=1e-9)
    assert r["ci_high"] == pytest.approx(min(above), abs=1e-9)
    assert r["ci_low"] < r["ci_high"]  # never zero width, even at 0 or 1


def test_poi_score_interval_at_complete_separation_is_not_zero_width():
    # 3 vs 3 all above: the bootstrap says [1, 1]; the score interval has width, and only just excludes 1/2
    # (0.501), where the exact test cannot reject at 5% (p = 0.1: 2 of 20 splits are as extreme)
    x, y = [3.0, 4.0, 5.0], [0.0, 1.0, 2.0]
    r = S.poi_score_interval(x, y)
    assert r["estimate"] == 1.0 and r["ci_high"] == 1.0 and r["ci_low"] == pytest.approx(0.501, abs=5e-4)
    boot = S.probability_of_improvement(np.array(x)[:, None], np.array(y)[:, None], reps=300)
    assert (boot["ci_low"], boot["ci_high"]) == (1.0, 1.0)
    assert not S.excludes_null(boot["ci_low"], boot["ci_high"], 0.5)  # zero width: decides nothing
    assert S.poi_permutation_test(x, y)["p_value"] == pytest.approx(0.1)


def test_poi_score_interval_is_mirror_symmetric():
    x, y = [0.9, 0.2, 0.95, 0.4, 0.7], [0.1, 0.5, 0.3, 0.6]
    a, b = S.poi_score_interval(x, y), S.poi_score_interval(y, x)
    assert a["estimate"] == pytest.approx(1 - b["estimate"])
    assert (a["ci_low"], a["ci_high"]) == pytest.approx((1 - b["ci_high"], 1 - b["ci_low"]), abs=1e-9)


# -- P(A > B): permutation test -------------------------------------------------------------------------------------


def test_poi_permutation_test_is_exact_at_small_n():
    # 3 vs 3 separated: 1 of the C(6, 3) = 20 splits is as extreme on each side
    r = S.poi_permutation_test([3.0, 4.0, 5.0], [0.0, 1.0, 2.0])
    assert r["exact"] and r["estimate"] == 1.0
    assert r["p_value"] == pytest.approx(0.1)
    assert S.poi_permutation_test([3.0, 4, 5], [0.0, 1, 2], alternative="greater")["p_value"] == pytest.approx(0.05)


@pytest.mark.parametrize("alternative", ["two-sided", "greater", "less"])
def test_poi_permutation_test_matches_scipy_s_exact_mann_whitney_without_ties(alternative):
    rng = np.random.default_rng(3)
    x, y = rng.normal(0.5, 1, 6), rng.normal(0, 1, 5)
    r = S.poi_permutation_test(x, y, alternative=alternative)
    ref = ss.mannwhitneyu(x, y, alternative=alternative, method="exact")
    assert r["p_value"] == pytest.approx(ref.pvalue, rel=1e-9)
    assert r["estimate"] == pytest.approx(ref.statistic / 30)


def test_poi_permutation_test_with_ties_and_monte_carlo_is_seeded():
    x, y = [0.97] * 4 + [0.5], [0.97] * 3 + [0.0, 0.0]
    r = S.poi_permutation_test(x, y)
    assert r["exact"] and 0 < r["p_value"] <= 1
    big_x, big_y = np.arange(20.0) + 0.5, np.arange(20.0)  # C(40, 20) splits: drawn, not enumerated
    a = S.poi_permutation_test(big_x, big_y, resamples=999, seed=1)
    assert not a["exact"] and a == S.poi_permutation_test(big_x, big_y, resamples=999, seed=1)
    state = np.random.get_state()[1].copy()
    S.poi_permutation_test(big_x, big_y, resamples=99, seed=2)
    assert (np.random.get_state()[1] == state).all()


# -- the paired design ----------------------------------------------------------------------------------------------


def test_paired_improvement_against_scipy_sign_and_signed_rank_tests():
    b = np.array([0.5, 0.6, 0.2, 0.9, 0.4, 0.3])
    a = b + np.array([0.1, 0.3, -0.05, 0.2, 0.4, 0.25])
    r = S.paired_improvement(a, b)
    assert (r["wins"], r["losses"], r["ties"], r["n_pairs"], r["n_runs"]) == (5, 1, 0, 6, 6)
    assert r["estimate"] == pytest.approx(5 / 6)
    assert r["sign_p_value"] == pytest.approx(ss.binomtest(5, 6).pvalue)
    assert r["wilcoxon_p_value"] == pytest.approx(ss.wilcoxon(a - b, method="exact").pvalue)
    assert (r["ci_low"], r["ci_high"]) == S.wilson_interval(5, 6)


def test_paired_improvement_leaves_identical_seeds_out_of_the_decision():
    # a WorldCloner that never froze is PPO on that seed: the pair says nothing about which is better
    ppo = np.array([0.97, 0.95, 0.0, 0.96, 0.9])
    wc = np.array([0.97, 0.99, 0.5, 0.96, 0.95])  # seeds 0 and 3 identical by construction
    r = S.paired_improvement(wc, ppo)
    assert (r["wins"], r["losses"], r["ties"], r["n_runs"]) == (3, 0, 2, 3)
    assert r["sign_p_value"] == pytest.approx(0.25)
    assert (r["ci_low"], r["ci_high"]) == S.wilson_interval(3, 3)
    same = S.paired_improvement(ppo, ppo)
    assert same["n_runs"] == 0 and math.isnan(same["estimate"]) and math.isnan(same["ci_low"])
    assert same["sign_p_value"] == 1.0 and same["wilcoxon_p_value"] == 1.0


@pytest.mark.parametrize("alternative, expected", [("greater", 0.5), ("less", 1.0), ("two-sided", 1.0)])
def test_paired_improvement_with_one_untied_seed_enumerates_its_two_sign_flips(alternative, expected):
    # scipy's permutation_test refuses one observation; the exact test over the 2 flips is 1/2 toward the data
    r = S.paired_improvement([0.5, 0.9, 0.9], [0.4, 0.9, 0.9], alternative=alternative)
    assert (r["wins"], r["losses"], r["ties"], r["estimate"]) == (1, 0, 2, 1.0)
    assert r["wilcoxon_p_value"] == expected and (r["ci_low"], r["ci_high"]) == S.wilson_interval(1, 1)
    assert r["sign_p_value"] == pytest.approx(expected)   # the binomial test of 1 win in 1 says the same


# -- no decision on a degenerate interval ---------------------------------------------------------------------------


@pytest.mark.parametrize("low, high, null, expected", [
    (0.55, 0.9, 0.5, True), (0.1, 0.45, 0.5, True), (0.4, 0.7, 0.5, False),
    (0.5, 0.8, 0.5, False),                         # touching the null is not excluding it
    (0.5, 0.5, 0.5, False), (1.0, 1.0, 0.5, False),  # zero width: the bootstrap could not move
    (0.0, 0.0, 0.0, False), (math.nan, math.nan, 0.5, False), (math.nan, 0.9, 0.0, False),
])
def test_excludes_null_never_decides_on_a_zero_width_or_missing_interval(low, high, null, expected):
    assert S.excludes_null(low, high, null) is expected


def test_excludes_null_is_vectorised():
    out = S.excludes_null(np.array([0.6, 1.0, 0.2]), np.array([0.9, 1.0, 0.7]), 0.5)
    assert out.tolist() == [True, False, False]


def test_no_helper_decides_0_of_29_against_0_of_10():
    # what the percentile bootstrap does here: every resample is 0 - 0
    assert S.aggregate({"a": np.zeros(29)}, "mean", reps=200)[["ci_low", "ci_high"]].iloc[0].tolist() == [0, 0]
    r = S.newcombe_difference(0, 29, 0, 10)
    assert not S.excludes_null(r["ci_low"], r["ci_high"], 0.0)
    assert not S.excludes_null(0.0, 0.0, 0.5)
    p = S.poi_score_interval(np.zeros(29), np.zeros(10))
    assert p["estimate"] == 0.5 and not S.excludes_null(p["ci_low"], p["ci_high"], 0.5)
    assert S.poi_permutation_test(np.zeros(29), np.zeros(10))["p_value"] == 1.0


# -- bad input ------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("call, words", [
    (lambda: S.wilson_interval(6, 5), "successes"),
    (lambda: S.wilson_interval(-1, 5), "successes"),
    (lambda: S.wilson_interval(1.5, 5), "successes"),
    (lambda: S.wilson_interval(0, 0), "n"),
    (lambda: S.wilson_interval(1, 5, confidence=1.0), "confidence"),
    (lambda: S.wilson_interval(1, 5, confidence=0), "confidence"),
    (lambda: S.wilson_interval(np.array([], dtype=int), 5), "empty"),
    (lambda: S.newcombe_difference(30, 29, 0, 10), "k1"),
    (lambda: S.newcombe_difference(3, 29, -1, 10), "k2"),
    (lambda: S.newcombe_difference(3, 0, 1, 10), "n1"),
    (lambda: S.newcombe_difference(3, 29, 1, 10, confidence=95), "confidence"),
    (lambda: S.poi_score_interval([], [1.0]), "empty"),
    (lambda: S.poi_score_interval([1.0, math.nan], [1.0]), "NaN"),
    (lambda: S.poi_score_interval([1.0], [1.0], confidence=-0.5), "confidence"),
    (lambda: S.poi_score_interval(np.ones((3, 2)), [1.0]), "one task"),
    (lambda: S.poi_permutation_test([1.0], []), "empty"),
    (lambda: S.poi_permutation_test([1.0], [2.0], alternative="bigger"), "alternative"),
    (lambda: S.poi_permutation_test([1.0], [2.0], resamples=0), "resamples"),
    (lambda: S.paired_improvement([1.0, 2.0], [1.0]), "same number"),
    (lambda: S.paired_improvement([], []), "empty"),
    (lambda: S.excludes_null(0.2, 0.1, 0.0), "above"),
])
def test_bad_input_is_a_value_error_naming_it(call, words):
    with pytest.raises(ValueError, match=words):
        call()


def test_excludes_null_pairs_with_every_interval_here():
    # every interval function returns a row excludes_null (and verdicts.Claim.check) can read
    rows = [S.newcombe_difference(9, 10, 3, 10), S.poi_score_interval([1.0, 2, 3], [0.0, 0.5, 4]),
            S.paired_improvement([1.0, 2, 3], [0.0, 0.5, 4])]
    for row in rows:
        assert {"estimate", "ci_low", "ci_high"} <= set(row)
        S.excludes_null(row["ci_low"], row["ci_high"], 0.5)
    # plain Python numbers for one interval, as stats.rate gives: a notebook prints them as they are
    assert all(type(v) in (int, float, bool) for row in rows for v in row.values())
