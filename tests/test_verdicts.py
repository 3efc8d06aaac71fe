"""The one verdict rule: read from CIs, never from point estimates, from a zero-width interval, or from an
interval over fewer runs than its statistic's smallest trustworthy n (otta_lib.coverage.INTERVALS)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from otta_lib import coverage as C
from otta_lib import stats as S
from otta_lib import verdicts as V

R, NR, INC, NT = V.REPRODUCED, V.NOT_REPRODUCED, V.INCONCLUSIVE, V.NOT_TESTABLE


def test_the_four_verdicts_are_the_documented_words():
    assert V.VERDICTS == ("reproduced", "not reproduced", "inconclusive", "not testable at this scale")


@pytest.mark.parametrize(
    "ci, expected",
    [((0.55, 0.9), R), ((0.1, 0.45), NR), ((0.4, 0.7), INC),
     # the boundary: "better" is P > 0.5, so a CI touching 0.5 from above is not all "better", one touching it
     # from below has no "better" value in it
     ((0.5, 0.8), INC), ((0.2, 0.5), NR),
     # a zero-width interval decides nothing (stats.excludes_null): [1, 1] is the bootstrap of runs that
     # separate completely, [0.5, 0.5] that of runs that all scored the same. This pin was ((1.0, 1.0), R):
     # it read a bootstrap that could not move as certainty
     ((1.0, 1.0), NT), ((0.5, 0.5), NT), ((0.0, 0.0), NT)],
)
def test_better_reads_the_poi_interval_against_one_half(ci, expected):
    assert V.verdict(ci, "better", 5, statistic="poi_score") == expected


def test_worse_is_the_mirror_image():
    assert V.verdict((0.1, 0.45), "worse", 5, statistic="poi_score") == R
    assert V.verdict((0.55, 0.9), "worse", 5, statistic="poi_score") == NR
    assert V.verdict((0.4, 0.6), "worse", 5, statistic="poi_score") == INC


def test_threshold_claims():
    # "X >= 0.9": all of [0.9, 0.95] is >= 0.9; none of [0.5, 0.89] is
    assert V.verdict((0.9, 0.95), ">=", 5, value=0.9, statistic="wilson") == R
    assert V.verdict((0.5, 0.89), ">=", 5, value=0.9, statistic="wilson") == NR
    assert V.verdict((0.85, 0.95), ">=", 5, value=0.9, statistic="wilson") == INC
    assert V.verdict((0.9, 0.95), ">", 5, value=0.9, statistic="wilson") == INC  # strict: 0.9 itself is not above
    assert V.verdict((1e5, 2e5), "<=", 10, value=2e5, statistic="iqm_bootstrap") == R
    assert V.verdict((2.1e5, 3e5), "<", 10, value=2e5, statistic="iqm_bootstrap") == NR
    # a zero-width interval decides no threshold claim either (an IQM bootstrap of 10 runs that all scored 0.97)
    assert V.verdict((0.97, 0.97), ">=", 10, value=0.9, statistic="iqm_bootstrap") == NT


def test_not_testable_cases():
    # fewer runs than the statistic's smallest trustworthy n, on either side of a comparison, whatever the
    # interval says
    assert V.verdict((0.8, 0.9), "better", 2, statistic="poi_score") == NT
    assert V.verdict((0.8, 0.9), "better", (5, 4), statistic="poi_score") == NT
    assert V.verdict((0.8, 0.9), "better", (5, 5), statistic="poi_score") == R
    # no interval: the metric is undefined on every run, or the library withheld it
    assert V.verdict((math.nan, math.nan), ">=", 5, value=0.9, statistic="wilson") == NT
    assert V.verdict((None, None), ">=", 5, value=0.9, statistic="wilson") == NT
    # a stated reason the metric cannot answer here
    assert V.verdict((0.8, 0.9), "better", 5, statistic="poi_score",
                     untestable="the old path already meets the threshold") == NT


@pytest.mark.parametrize("name", sorted(C.INTERVALS))
def test_each_statistic_is_read_only_from_its_trustworthy_n(name):
    # the minimum is the committed coverage simulation's (Newcombe 3, Wilson 5, P(A>B) score 5, paired 5, IQM
    # bootstrap 10, P(A>B) bootstrap 20), and no caller can lower it: verdict has no min_runs
    least = C.INTERVALS[name].min_n
    assert V.minimum_runs(name) == max(least, S.MIN_RUNS)
    assert V.verdict((0.6, 0.9), ">", least, value=0.5, statistic=name) == R
    assert V.verdict((0.6, 0.9), ">", least - 1, value=0.5, statistic=name) == NT
    assert V.verdict((0.6, 0.9), ">", (least, least - 1), value=0.5, statistic=name) == NT
    with pytest.raises(TypeError):
        V.verdict((0.6, 0.9), ">", 100, value=0.5, statistic=name, min_runs=1)


def test_the_interval_a_verdict_reads_must_be_named():
    with pytest.raises(TypeError, match="statistic"):
        V.verdict((0.6, 0.9), "better", 50)
    with pytest.raises(ValueError, match="statistic must name"):
        V.verdict((0.6, 0.9), "better", 50, statistic="bootstrap")


def test_two_rates_that_both_scored_zero_cannot_tell():
    # Chapter 4's claim (3) on the shipped data: 0 of 29 diversity runs and 0 of 10 other runs found the shortcut.
    # The bootstrap of P(A > B) over those 0/1 outcomes is the zero-width [0.5, 0.5], which the old rule read as
    # "not reproduced"; Newcombe's interval for the difference of the two rates is about [-0.28, 0.12]
    boot = S.probability_of_improvement(np.zeros((29, 1)), np.zeros((10, 1)), reps=200)
    assert (boot["ci_low"], boot["ci_high"]) == (0.5, 0.5)
    assert V.verdict(boot, "better", (29, 10), statistic="poi_bootstrap") == NT
    d = S.rate_difference([False] * 29, [False] * 10)
    assert d["interval"] == "newcombe" and d["ci_low"] == pytest.approx(-0.28, abs=0.01)
    assert d["ci_high"] == pytest.approx(0.12, abs=0.01)
    claim = V.Claim("diversity methods find the shortcut more often", ">", 0.0, measure="rate difference")
    row = claim.check(d)
    assert row.verdict == INC and row.n == "29 vs 10"
    assert row.runs_needed == "> 30"  # at an effect of nothing, no number of seeds decides


def test_verdict_reads_rows_from_stats():
    row = S.aggregate({"a": np.linspace(0.95, 0.98, 10)}, "mean", reps=200).iloc[0]
    assert V.verdict(row, ">=", int(row["n_runs"]), value=0.9, statistic="iqm_bootstrap") == R
    five = S.aggregate({"a": np.linspace(0.95, 0.98, 5)}, "mean", reps=200).iloc[0]  # under the bootstrap's 10
    assert V.verdict(five, ">=", int(five["n_runs"]), value=0.9, statistic="iqm_bootstrap") == NT
    poi = S.poi_score_interval(np.arange(5.0) + 10, np.arange(5.0))
    assert V.verdict(poi, "better", (poi["n_x"], poi["n_y"]), statistic="poi_score") == R


def test_verdict_bad_input():
    kw = dict(statistic="poi_score")
    with pytest.raises(ValueError, match="claim kind"):
        V.verdict((0.1, 0.2), "higher", 5, **kw)
    with pytest.raises(ValueError, match="needs a finite value"):
        V.verdict((0.1, 0.2), ">=", 5, **kw)
    with pytest.raises(ValueError, match="against 0.5"):
        V.verdict((0.1, 0.2), "better", 5, value=0.6, **kw)
    with pytest.raises(ValueError, match="run count"):
        V.verdict((0.1, 0.2), "better", 2.5, **kw)
    with pytest.raises(ValueError, match="run count"):
        V.verdict((0.1, 0.2), "better", True, **kw)
    with pytest.raises(ValueError, match="above its high"):
        V.verdict((0.3, 0.2), "better", 5, **kw)
    with pytest.raises(ValueError, match="pair"):
        V.verdict(0.3, "better", 5, **kw)


def test_combine_over_tasks():
    assert V.combine([R, R, R]) == R
    assert V.combine([R, NR, R]) == NR                 # "on every task": one refutation refutes
    assert V.combine([R, INC, R]) == INC
    assert V.combine([R, NT, R]) == NT                 # only an untestable task stands between it and "all"
    assert V.combine([R, NT, INC]) == NT
    # "on most tasks" (2 of 3)
    assert V.combine([R, R, NR], "majority") == R
    assert V.combine([R, NR, NR], "majority") == NR
    assert V.combine([R, INC, NR], "majority") == INC
    assert V.combine([R, NT, NR], "majority") == NT
    assert V.combine([NT, NT, NT, NT], 1) == NT
    assert V.combine([NR, NR, INC, NR], 1) == INC
    with pytest.raises(ValueError, match="at_least"):
        V.combine([R, R], 3)
    with pytest.raises(ValueError, match="verdicts"):
        V.combine(["yes"])
    with pytest.raises(ValueError, match="verdicts"):
        V.combine([])


def test_claim_and_ledger():
    claim = V.Claim("NoisyNets adapts better than PPO on DoorKeyChange", "better", reference="Table 4.3",
                    thesis="8.13 vs 7.72", measure="P(NoisyNets > PPO), Tr-AUC (step-weighted)")
    assert claim.value == 0.5 and claim.threshold == "P(A > B) > 0.5"
    row = claim.check(0.72, (0.58, 0.85), (5, 5), statistic="poi_score")
    assert row.verdict == R and row.ours == "0.72 [0.58, 0.85] (n=5 vs 5)" and row.n == "5 vs 5"
    # every row writes its threshold and the interval it read, with the n from which that interval holds
    assert row.measure.endswith("; threshold: P(A > B) > 0.5")
    assert row.interval == "Newcombe's score interval (P(A > B)); trustworthy from n = 5"
    assert row.runs_needed.isdigit() or row.runs_needed == "> 30"
    # under the statistic's minimum no interval is printed and the verdict is not testable, with the runs needed
    four = claim.check(0.72, (0.58, 0.85), (5, 4), statistic="poi_score")
    assert four.verdict == NT and four.ours == "0.72 (n=5 vs 4, no CI)" and four.runs_needed
    short = claim.check(dict(estimate=0.72, ci_low=math.nan, ci_high=math.nan, n_x=5, n_y=2, interval="poi_score"))
    assert short.verdict == NT and short.ours == "0.72 (n=5 vs 2, no CI)"
    floor = V.Claim("PPO adapts to LavaProof within 2.05e4 steps", "<=", 2.05e4, reference="Table 4.2",
                    thesis="2.05e4 ± 0")
    undefined = floor.check(float("nan"), (math.nan, math.nan), 0, statistic="iqm_bootstrap",
                            untestable="the old path already meets the threshold")
    assert undefined.verdict == NT and undefined.ours == "— (n=0)" and undefined.note.startswith("the old path")
    assert undefined.runs_needed == "none: this task cannot answer (see note)"
    values = np.linspace(1e4, 1.6e4, 10)
    agg_row = S.aggregate({"ppo": values}, "iqm", reps=200).iloc[0]
    assert floor.check(agg_row, statistic="iqm_bootstrap").verdict == R
    # an IQM's runs needed is simulated from the per-run spread, given as observed=(iqm, sd)
    assert floor.check(agg_row, statistic="iqm_bootstrap", observed=(agg_row["estimate"], values.std())).runs_needed == "10"
    assert floor.check(agg_row, statistic="iqm_bootstrap").runs_needed.startswith(">= 10")
    table = V.ledger([row, short, undefined])
    assert list(table.columns) == ["claim", "reference", "thesis", "measure", "ours", "n", "verdict", "runs_needed",
                                   "interval", "note"]
    assert list(table["verdict"]) == [R, NT, NT]
    with pytest.raises(ValueError, match="claim kind"):
        V.Claim("bad", "bigger")
    with pytest.raises(ValueError, match="needs the estimate"):
        claim.check(0.5)
    with pytest.raises(ValueError, match="needs statistic"):
        claim.check(0.72, (0.58, 0.85), (5, 5))
    with pytest.raises(ValueError, match="not statistic"):
        claim.check(dict(estimate=0.7, ci_low=0.6, ci_high=0.8, n_x=5, n_y=5, interval="poi_score"),
                    statistic="poi_bootstrap")
    with pytest.raises(TypeError):
        V.ledger([{"claim": "x"}])


def test_a_failure_to_adapt_reads_as_one_in_a_ledger_cell():
    # Chapter 6: WorldCloner's LavaHurts adaptive efficiency over 5 runs that converged on the first task and
    # none on the second read "undefined (n=5)"; PPO's read n=4 beside a column of n=5
    per_run = pd.DataFrame(dict(
        agent=["worldcloner"] * 5 + ["ppo"] * 5, converged_source=True,
        converged_target=[False] * 5 + [True, True, True, False, True],
        old_solution_meets_threshold=False,
        adaptive_efficiency=[np.nan] * 5 + [2.1e5, 6.6e4, 3.1e5, np.nan, 2.0e5]))
    wc = S.efficiency_over_runs(per_run[per_run["agent"] == "worldcloner"], "adaptive_efficiency", reps=200)
    assert S.format_ci(wc) == "failed to adapt (0 of 5)"
    ppo = S.efficiency_over_runs(per_run[per_run["agent"] == "ppo"], "adaptive_efficiency", reps=200)
    assert S.format_ci(ppo).endswith("(n=4 of 5: 1 failed to adapt)")
    # on a shortcut every run's old path already met the level: undefined, and said why
    lp = per_run.assign(converged_target=True, old_solution_meets_threshold=True, adaptive_efficiency=np.nan)
    assert S.format_ci(S.efficiency_over_runs(lp.iloc[:4], "adaptive_efficiency")) == \
        "undefined: old path already met the level (n=4)"
