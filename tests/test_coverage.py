"""Coverage of the project's 95% intervals at its n (issue 34 §2), and the runs a decision needs (§4).

Pins, on synthetic runs of known truth: every interval the project decides with covers the truth in >= 90% of
simulated studies at the n ``coverage.INTERVALS`` declares as its minimum (and at every larger n of the grid); the
percentile bootstrap over 3 runs does not, by far; no zero-width interval counts as a decision. Monte Carlo error
is allowed for (a fixed seed, and a tolerance of three standard errors at 90%); where the coverage of an interval
can be computed exactly, it is.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
import pytest
from scipy.stats import binom

from otta_lib import coverage as C
from otta_lib import stats as S


def tolerance(studies: int) -> float:
    """Three Monte Carlo standard errors of a coverage of 90% over ``studies`` studies."""
    return 3 * math.sqrt(C.TRUSTWORTHY * (1 - C.TRUSTWORTHY) / studies)


#: Intervals the project decides with, and the studies per n the test affords for each (bootstraps are costly).
DECIDING = {"wilson": 4000, "newcombe": 4000, "sign_wilson": 4000, "poi_score": 2000, "iqm_bootstrap": 500}


# -- the declared minimum n holds ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name, studies", [(k, v) for k, v in DECIDING.items() if k != "iqm_bootstrap"])
def test_score_intervals_cover_at_their_declared_minimum_n_and_above(name, studies):
    iv = C.INTERVALS[name]
    ns = tuple(n for n in C.GRID if n >= iv.min_n)
    table = C.coverage(name, ns=ns, studies=studies, seed=1)
    low = table[table["coverage"] < C.TRUSTWORTHY - tolerance(studies)]
    assert low.empty, f"{name} below 90% at its declared n:\n{low[['process', 'n', 'coverage']]}"
    assert (table["degenerate"] == 0).all()  # score intervals always have width


def test_the_iqm_bootstrap_covers_at_its_declared_minimum_n():
    iv = C.INTERVALS["iqm_bootstrap"]
    studies = DECIDING["iqm_bootstrap"]
    table = C.coverage(iv, ns=(iv.min_n,), studies=studies, seed=1)
    assert (table["coverage"] >= C.TRUSTWORTHY - tolerance(studies)).all(), table[["process", "coverage"]]


def test_every_interval_declares_a_minimum_n_on_the_grid():
    for iv in C.INTERVALS.values():
        assert iv.min_n in C.GRID and iv.kind in C.KINDS and C.PROCESSES[iv.kind]
    # at 3 runs only Newcombe's difference of two rates holds (see the exact checks below for the others)
    assert {k: v.min_n for k, v in C.INTERVALS.items()} == {
        "wilson": 5, "newcombe": 3, "poi_score": 5, "sign_wilson": 5, "iqm_bootstrap": 10, "poi_bootstrap": 20}


# -- and the smaller n do not: exact where the data are discrete ---------------------------------------------------


def _wilson_exact_coverage(p: float, n: int) -> float:
    k = np.arange(n + 1)
    low, high = S.wilson_interval(k, n)
    return float(binom.pmf(k, n, p)[(low <= p) & (p <= high)].sum())


def test_wilson_over_3_runs_misses_rates_near_0_and_1_exactly():
    # 1 success of 3 gives [0.06, 0.79], which excludes 0.05: coverage is P(0 successes) = 0.95^3
    assert _wilson_exact_coverage(0.05, 3) == pytest.approx(0.95 ** 3)
    assert _wilson_exact_coverage(0.05, 3) < C.TRUSTWORTHY
    assert min(_wilson_exact_coverage(p, 5) for p in (0.05, 0.2, 0.5, 0.8, 0.95)) >= C.TRUSTWORTHY


def _poi_score_exact_coverage_at_one_half(n: int) -> float:
    # continuous runs of one distribution: every split of the 2n ranks is equally likely
    covered = []
    for xs in itertools.combinations(range(2 * n), n):
        ys = [i for i in range(2 * n) if i not in xs]
        r = S.poi_score_interval(np.array(xs, float), np.array(ys, float))
        covered.append(r["ci_low"] <= 0.5 <= r["ci_high"])
    return float(np.mean(covered))


def test_poi_score_interval_over_3_runs_is_on_the_bar_not_above_it():
    # 3 vs 3: the 2 of 20 orders that separate completely exclude 1/2, so a "decision" at P = 1/2 is made in
    # 10% of studies, twice the nominal 5%, where the exact test cannot reject at all (p = 0.1): hence min_n 5
    assert _poi_score_exact_coverage_at_one_half(3) == pytest.approx(0.9)
    assert _poi_score_exact_coverage_at_one_half(5) == pytest.approx(1 - 14 / 252)


# -- the percentile bootstrap over 3 runs does not hold ------------------------------------------------------------


def test_a_bootstrap_over_3_runs_has_10_distinct_resamples():
    # the multisets of 3 drawn from 3 runs: C(3 + 3 - 1, 3); the bootstrap's whole distribution lives on them
    x = np.array([[0.1], [0.5], [0.9]])
    seen = []

    def record(resamples):  # the resamples the project's kernel draws, sorted: one multiset each
        seen.append(np.sort(resamples[:, :, 0], axis=1))
        return resamples[:, 0, 0]

    with S._seeded(0):
        S._percentile_interval([x], record, 2000, 0.95)
    assert len(np.unique(np.concatenate(seen), axis=0)) == math.comb(3 + 3 - 1, 3) == 10


@pytest.mark.parametrize("name", ["iqm_bootstrap", "poi_bootstrap"])
def test_the_percentile_bootstrap_over_3_runs_covers_far_below_90_percent(name):
    studies = 400
    table = C.coverage(name, ns=(3,), studies=studies, seed=2)
    # well below, not just below: the worst process and the typical one are more than 3 standard errors under
    assert table["coverage"].min() < 0.80
    assert table["coverage"].median() < C.TRUSTWORTHY - tolerance(studies)


def test_the_p_a_b_bootstrap_is_zero_width_in_many_studies_at_3_runs_and_those_decide_nothing():
    low, high = C.simulate("poi_bootstrap", C.normal_shift(0.9), 3, studies=400, seed=3)
    degenerate = high == low
    assert degenerate.mean() > 0.4  # complete separation: every resample gives P = 1
    assert not S.excludes_null(low[degenerate], high[degenerate], 0.5).any()
    assert C.decision_rate("poi_bootstrap", C.normal_shift(0.9), 3, 0.5, studies=400, seed=3) <= 1 - degenerate.mean()


# -- the simulation runs the project's own bootstrap ---------------------------------------------------------------


def test_the_simulated_iqm_bootstrap_is_stats_aggregate_for_one_study():
    x = np.random.default_rng(0).beta(8, 2, 10)
    low, high = C.INTERVALS["iqm_bootstrap"].bounds((x[None],), 10, confidence=0.95, seed=7, reps=500)
    ref = S.aggregate({"a": x}, "iqm", reps=500, seed=C._bootstrap_seed(7)).iloc[0]
    assert (low[0], high[0]) == (ref["ci_low"], ref["ci_high"])


def test_the_simulated_poi_bootstrap_is_stats_probability_of_improvement_for_one_study():
    rng = np.random.default_rng(1)
    x, y = rng.normal(0.5, 1, 5), rng.normal(0, 1, 5)
    low, high = C.INTERVALS["poi_bootstrap"].bounds((x[None], y[None]), 5, confidence=0.95, seed=7, reps=500)
    ref = S.probability_of_improvement(x[:, None], y[:, None], reps=500, seed=C._bootstrap_seed(7))
    assert (low[0], high[0]) == (ref["ci_low"], ref["ci_high"])


def test_the_simulated_score_intervals_are_the_stats_functions():
    x, y = C.normal_shift(0.7).draw(np.random.default_rng(2), 5, 3)
    lo, hi = C.INTERVALS["poi_score"].bounds((x, y), 5, confidence=0.95, seed=0, reps=1)
    for i in range(3):
        r = S.poi_score_interval(x[i], y[i])
        assert (lo[i], hi[i]) == pytest.approx((r["ci_low"], r["ci_high"]), abs=1e-15)
    lo, hi = C.INTERVALS["sign_wilson"].bounds((np.array([3, 0]), np.array([1, 0])), 5, confidence=0.95, seed=0,
                                              reps=1)
    assert (lo[0], hi[0]) == S.wilson_interval(3, 4) and math.isnan(lo[1])  # every seed tied: no interval


def test_coverage_is_seeded_and_names_its_columns():
    a = C.coverage("wilson", ns=(5, 10), studies=300, seed=4)
    assert a.equals(C.coverage("wilson", ns=(5, 10), studies=300, seed=4))
    assert list(a.columns) == ["interval", "process", "truth", "n", "studies", "coverage", "mc_se", "degenerate",
                               "median_width"]
    assert len(a) == 2 * len(C.PROCESSES["rate"])


def test_process_truths_are_the_statistic_of_the_distribution():
    assert C.normal_shift(0.7).truth == 0.7
    # the population IQM of the mixture and the betas, against a large sample's IQM
    rng = np.random.default_rng(5)
    for proc in (C.beta_scores(8, 2), C.failure_mixture(0.2)):
        big = proc.draw(rng, 200_000, 1)[0]
        assert S.iqm(big) == pytest.approx(proc.truth, abs=2e-3)
    x, y = C.discrete_pair((0.2, 0.2, 0.6), (0.6, 0.2, 0.2)).draw(rng, 2000, 1)
    assert S._poi(x.T, y.T) == pytest.approx(C.discrete_pair((0.2, 0.2, 0.6), (0.6, 0.2, 0.2)).truth, abs=0.01)


# -- minimum_trustworthy_n ------------------------------------------------------------------------------------------


def test_minimum_trustworthy_n_takes_the_worst_process_and_every_larger_n():
    rows = [("a", "p", 3, 0.95), ("a", "p", 5, 0.85), ("a", "p", 10, 0.92), ("a", "p", 20, 0.93),  # a dip at 5
            ("a", "q", 3, 0.80), ("a", "q", 5, 0.95), ("a", "q", 10, 0.95), ("a", "q", 20, 0.95),
            ("b", "p", 3, 0.5), ("b", "p", 5, 0.6), ("b", "p", 10, 0.7), ("b", "p", 20, 0.89)]
    table = pd.DataFrame(rows, columns=["interval", "process", "n", "coverage"])
    assert C.minimum_trustworthy_n(table) == {"a": 10, "b": None}
    assert C.minimum_trustworthy_n(table, level=0.5) == {"a": 3, "b": 3}


# -- runs_needed ----------------------------------------------------------------------------------------------------


def test_runs_needed_says_no_number_of_seeds_answers_0_of_29_against_0_of_10():
    r = C.runs_needed("rate_difference", (0.0, 0.0), studies=300)
    assert r["runs"] is None and r["text"] == "> 30" and r["power"] == 0.0 and r["interval"] == "newcombe"


def test_runs_needed_for_a_rate_of_1_against_a_threshold_of_0_8_is_the_wilson_bound():
    # every run succeeds: Wilson's low bound n / (n + z^2) passes 0.8 from n > 4 z^2 = 15.4, so 20 on the grid
    r = C.runs_needed("rate", 1.0, 0.8, studies=200)
    assert (r["runs"], r["text"], r["power"]) == (20, "20", 1.0)
    assert C.runs_needed("rate", 1.0, 0.8, ns=(3, 5, 10), studies=200)["text"] == "> 10"


def test_runs_needed_never_counts_an_n_the_interval_does_not_hold_at():
    # 3 of 3 already excludes 0.2 by Wilson, but Wilson is trusted from 5 runs
    assert S.wilson_interval(3, 3)[0] > 0.2
    assert C.runs_needed("rate", 1.0, 0.2, studies=200)["runs"] == 5


def test_runs_needed_for_p_a_b_grows_as_the_effect_shrinks():
    big, small = C.runs_needed("poi", 0.95, studies=300), C.runs_needed("poi", 0.7, studies=300)
    assert big["runs"] is not None and big["power"] >= C.POWER and big["interval"] == "poi_score"
    assert small["runs"] is None or small["runs"] > big["runs"]
    assert C.runs_needed("poi", 0.5, studies=300)["runs"] is None
    assert C.runs_needed("poi", 1.0, studies=300)["runs"] <= big["runs"]  # separation is taken as 0.99


def test_runs_needed_for_a_paired_design_counts_ties():
    none_tied = C.runs_needed("paired", (1.0, 0.0), studies=300)
    half_tied = C.runs_needed("paired", (1.0, 0.5), studies=300)
    assert none_tied["runs"] is not None and half_tied["runs"] is not None
    assert half_tied["runs"] >= none_tied["runs"]


# -- bad input ------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("call, words", [
    (lambda: C.coverage("nope"), "unknown interval"),
    (lambda: C.simulate("wilson", C.normal_shift(0.7), 5), "takes 'rate'"),
    (lambda: C.coverage("wilson", ns=(5, 3)), "increasing"),
    (lambda: C.coverage("wilson", ns=(0, 3)), "ns"),
    (lambda: C.coverage("wilson", ns=()), "ns"),
    (lambda: C.coverage("wilson", studies=0), "studies"),
    (lambda: C.coverage("wilson", confidence=1.5), "confidence"),
    (lambda: C.coverage("wilson", processes=[]), "empty"),
    (lambda: C.bernoulli(1.5), "p must be a probability"),
    (lambda: C.normal_shift(1.0), r"theta must be a probability in \(0, 1\)"),
    (lambda: C.discrete_pair((0.5, 0.6, 0.0), (1.0, 0.0, 0.0)), "summing to 1"),
    (lambda: C.paired_seeds(0.5, 1.0), "tie"),
    (lambda: C.minimum_trustworthy_n(pd.DataFrame()), "coverage"),
    (lambda: C.runs_needed("rate", 0.5), "null"),
    (lambda: C.runs_needed("mean", 0.5), "statistic"),
    (lambda: C.runs_needed("rate_difference", 0.5), r"\(p1, p2\)"),
    (lambda: C.runs_needed("poi", 0.7, power=1.0), "power"),
])
def test_bad_input_is_a_value_error_naming_it(call, words):
    with pytest.raises(ValueError, match=words):
        call()
