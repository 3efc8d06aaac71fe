"""rliable wrappers: estimates match their definitions, bootstrap CIs are deterministic for a seed and leave
numpy's global RNG alone, NaN and bad input are rejected with a clear error."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from rliable import library as rly
from rliable import metrics as rly_metrics
from scipy.stats import trim_mean

from otta_lib import stats as S

REPS = 300  # enough to exercise the bootstrap; CI uses 2,000 and the paper 50,000


@pytest.fixture
def scores():
    rng = np.random.default_rng(0)
    return {"ppo": rng.normal(0.5, 0.2, size=(10, 3)), "noisy": rng.normal(0.8, 0.1, size=(12, 3))}


def test_aggregate_estimates_and_shape(scores):
    df = S.aggregate(scores, ("iqm", "mean", "median"), reps=REPS)
    assert list(df.columns) == ["algorithm", "metric", "estimate", "ci_low", "ci_high", "n_runs"]
    assert list(df["algorithm"]) == ["ppo"] * 3 + ["noisy"] * 3
    for algo, x in scores.items():
        row = df[df["algorithm"] == algo].set_index("metric")
        assert row.loc["iqm", "estimate"] == pytest.approx(trim_mean(x.ravel(), 0.25))
        assert row.loc["mean", "estimate"] == pytest.approx(x.mean())
        assert row.loc["median", "estimate"] == pytest.approx(np.median(x.mean(axis=0)))
        assert (row["ci_low"] <= row["estimate"]).all() and (row["estimate"] <= row["ci_high"]).all()
        assert (row["n_runs"] == len(x)).all()


def test_iqm_is_symmetric_trimmed_mean():
    # 8 values: the IQM drops the 2 lowest and the 2 highest (the original code's slice was asymmetric)
    x = np.array([0, 1, 2, 3, 4, 5, 6, 100], dtype=float)
    est = S.aggregate({"a": x}, "iqm", reps=50)["estimate"].iloc[0]
    assert est == pytest.approx(3.5) == pytest.approx(trim_mean(x, 0.25))


def test_one_dimensional_scores_are_one_task():
    x = np.linspace(0, 1, 9)
    a = S.aggregate({"a": x}, reps=REPS)
    b = S.aggregate({"a": x[:, None]}, reps=REPS)
    pd.testing.assert_frame_equal(a, b)


def test_deterministic_and_restores_global_rng(scores):
    np.random.seed(1234)
    expected_next = np.random.rand(3)
    np.random.seed(1234)
    a = S.aggregate(scores, reps=REPS, seed=7)
    assert np.array_equal(np.random.rand(3), expected_next)  # the caller's stream is untouched
    b = S.aggregate(scores, reps=REPS, seed=7)
    pd.testing.assert_frame_equal(a, b)
    c = S.aggregate(scores, reps=REPS, seed=8)
    assert not np.allclose(a["ci_low"], c["ci_low"])
    pd.testing.assert_frame_equal(a[["estimate"]], c[["estimate"]])


def test_interval_of_one_algorithm_ignores_the_others(scores):
    alone = S.aggregate({"ppo": scores["ppo"]}, reps=REPS)
    together = S.aggregate({"noisy": scores["noisy"], "ppo": scores["ppo"]}, reps=REPS)
    pd.testing.assert_frame_equal(alone, together[together["algorithm"] == "ppo"].reset_index(drop=True))


def test_nan_policy(scores):
    x = scores["ppo"].copy()
    x[2, 1] = np.nan
    with pytest.raises(ValueError, match="'ppo'.*NaN in 1 of 10 runs"):
        S.aggregate({"ppo": x}, reps=REPS)
    df = S.aggregate({"ppo": x}, "mean", reps=REPS, nan_policy="omit")
    assert df["n_runs"].iloc[0] == 9
    assert df["estimate"].iloc[0] == pytest.approx(np.delete(x, 2, axis=0).mean())
    with pytest.raises(ValueError, match="no runs left"):
        S.aggregate({"ppo": np.full((3, 2), np.nan)}, reps=REPS, nan_policy="omit")


@pytest.mark.parametrize(
    "kwargs, match",
    [(dict(reps=0), "reps"), (dict(reps=2.5), "reps"), (dict(seed=-1), "seed"), (dict(confidence=1.0), "confidence"),
     (dict(metrics=("iqm", "max")), "'max'"), (dict(nan_policy="drop"), "nan_policy")],
)
def test_aggregate_bad_input(scores, kwargs, match):
    with pytest.raises(ValueError, match=match):
        S.aggregate(scores, **kwargs)


def test_aggregate_bad_scores():
    with pytest.raises(ValueError, match="'a'.*dimensions"):
        S.aggregate({"a": np.zeros((2, 2, 2))}, reps=REPS)
    with pytest.raises(ValueError, match="'a'.*infinite"):
        S.aggregate({"a": np.array([1.0, np.inf])}, reps=REPS)
    with pytest.raises(ValueError, match="non-empty dict"):
        S.aggregate({}, reps=REPS)
    with pytest.raises(ValueError, match="not numeric"):
        S.aggregate({"a": ["x", "y"]}, reps=REPS)


def test_probability_of_improvement(scores):
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(8, 2)), rng.normal(size=(6, 2))
    x[0, 0] = y[0, 0]  # a tie counts 1/2
    res = S.probability_of_improvement(x, y, reps=REPS)
    assert res["estimate"] == pytest.approx(rly_metrics.probability_of_improvement(x, y))
    assert res["ci_low"] <= res["estimate"] <= res["ci_high"]
    assert S.probability_of_improvement(x + 100, y, reps=REPS)["estimate"] == 1.0
    assert S.probability_of_improvement(x, x, reps=REPS)["estimate"] == 0.5
    assert S.probability_of_improvement(x, y, reps=REPS, seed=3) == S.probability_of_improvement(x, y, reps=REPS, seed=3)
    with pytest.raises(ValueError, match="same number of tasks"):
        S.probability_of_improvement(x, y[:, :1], reps=REPS)


def test_performance_profile(scores):
    taus = np.linspace(0, 1, 5)
    df = S.performance_profile(scores, taus, reps=REPS)
    assert list(df.columns) == ["algorithm", "tau", "estimate", "ci_low", "ci_high"]
    for algo, x in scores.items():
        got = df[df["algorithm"] == algo]
        assert np.allclose(got["estimate"], [(x > t).mean() for t in taus])
        assert (got["ci_low"] <= got["estimate"] + 1e-12).all()
    assert S.performance_profile(scores, taus, reps=REPS, seed=2).equals(S.performance_profile(scores, taus, reps=REPS, seed=2))
    with pytest.raises(ValueError, match="taus"):
        S.performance_profile(scores, [], reps=REPS)


@pytest.mark.parametrize("use_score_distribution", [True, False])
@pytest.mark.parametrize("shape", [(10, 1), (7, 3), (12, 5)])
def test_profile_functions_are_rliables_bit_for_bit(shape, use_score_distribution):
    # ties at a tau included: the comparison is strict in both
    scores = np.round(np.random.default_rng(4).random(shape), 1)
    taus = np.linspace(0, 1, 11)
    ours = (S.score_distribution if use_score_distribution else S.average_score_distribution)(scores, taus)
    theirs = (rly.score_distributions if use_score_distribution else rly.average_score_distributions)(scores, taus)
    assert np.array_equal(ours, theirs)
    df = S.performance_profile({"a": scores}, taus, reps=REPS, use_score_distribution=use_score_distribution)
    with S._seeded(0):
        prof, cis = rly.create_performance_profile({"a": scores}, taus, reps=REPS,
                                                   use_score_distribution=use_score_distribution)
    assert np.array_equal(df["estimate"], prof["a"])
    assert np.array_equal(df["ci_low"], cis["a"][0]) and np.array_equal(df["ci_high"], cis["a"][1])


def test_iqm_curve():
    rng = np.random.default_rng(2)
    curves = {"a": rng.random((10, 6)), "b": rng.random((7, 2, 6))}
    steps = np.arange(6) * 1000
    df = S.iqm_curve(curves, steps=steps, reps=REPS)
    a, b = df[df["algorithm"] == "a"], df[df["algorithm"] == "b"]
    assert list(a["step"]) == list(steps)
    assert np.allclose(a["estimate"], trim_mean(curves["a"], 0.25, axis=0))
    assert np.allclose(b["estimate"], trim_mean(curves["b"].reshape(-1, 6), 0.25, axis=0))
    assert (df["ci_low"] <= df["estimate"] + 1e-12).all() and (df["estimate"] <= df["ci_high"] + 1e-12).all()
    pd.testing.assert_frame_equal(df, S.iqm_curve(curves, steps=steps, reps=REPS))
    with pytest.raises(ValueError, match="steps has 3 values"):
        S.iqm_curve(curves, steps=[0, 1, 2], reps=REPS)
    with pytest.raises(ValueError, match="'a'.*dimensions"):
        S.iqm_curve({"a": np.zeros(4)}, reps=REPS)


def test_converged_runs_filter():
    per_run = pd.DataFrame(dict(agent=["ppo"] * 4, seed=range(4), converged_source=[True, True, False, True],
                                converged_target=[True, False, True, True], transfer_auc=[0.8, 0.7, 0.2, 0.9]))
    assert list(S.converged_runs(per_run)["seed"]) == [0, 1, 3]
    assert list(S.converged_runs(per_run, on=("source", "target"))["seed"]) == [0, 3]
    with pytest.raises(ValueError, match="'converged_target'"):
        S.converged_runs(per_run.drop(columns="converged_target"), on="target")
    with pytest.raises(ValueError, match="'converged_source' must be boolean"):
        S.converged_runs(per_run.assign(converged_source=[True, None, False, True]))
    with pytest.raises(ValueError, match="'both'"):
        S.converged_runs(per_run, on="both")


def test_censor_unadapted_ranks_a_run_that_never_readapted_below_every_run_that_did():
    # Task A: the method never re-converges (seeds 0-2), the baseline does in 3 of 4 runs (seed 3 never does);
    # seed 4 of the method never converged on the source and stays out. Task B: a shortcut, NaN everywhere.
    per_run = pd.DataFrame(dict(
        agent=["wc"] * 4 + ["ppo"] * 4 + ["wc", "ppo"], novelty=["A"] * 8 + ["B", "B"],
        seed=[0, 1, 2, 4, 0, 1, 2, 3, 0, 0],
        converged_source=[True, True, True, False, True, True, True, True, True, True],
        converged_target=[False, False, False, False, True, True, True, False, True, True],
        adaptive_efficiency=[np.nan] * 4 + [100.0, 300.0, 200.0, np.nan, np.nan, np.nan]))
    out = S.censor_unadapted(per_run, "adaptive_efficiency")
    assert list(out["adaptive_efficiency"].iloc[:3]) == [301.0] * 3 and out["adaptive_efficiency"].iloc[7] == 301.0
    assert np.isnan(out["adaptive_efficiency"].iloc[3])           # not converged on the source: not censored
    assert out["adaptive_efficiency"].iloc[4:7].tolist() == [100.0, 300.0, 200.0]
    assert out["adaptive_efficiency"].iloc[8:].isna().all()       # re-converged, metric undefined: left alone
    assert np.isnan(per_run["adaptive_efficiency"].iloc[0])       # a copy: the input is untouched
    poi = S.probability_of_improvement_over(out, "adaptive_efficiency", baseline="ppo", on="source", reps=REPS)
    a = poi[poi["novelty"] == "A"].iloc[0]
    # every (wc, ppo) pair: wc loses to the 3 re-converged ppo runs and ties the one that did not
    assert a["estimate"] == pytest.approx((3 * 0.5) / 12) and (a["n_x"], a["n_y"]) == (3, 4)
    # the thesis's both-tasks filter leaves no method run to compare
    both = S.probability_of_improvement_over(per_run, "adaptive_efficiency", baseline="ppo", on="thesis", reps=REPS)
    assert both[both["novelty"] == "A"].iloc[0]["n_x"] == 0
    with pytest.raises(ValueError, match="lower-is-better.*'transfer_auc'"):
        S.censor_unadapted(per_run.assign(transfer_auc=1.0), "transfer_auc")
    with pytest.raises(ValueError, match="'converged_target'"):
        S.censor_unadapted(per_run.drop(columns="converged_target"), "adaptive_efficiency")


def test_score_matrix():
    per_run = pd.DataFrame(dict(agent=["ppo", "ppo", "ppo", "dreamer"], novelty=["A", "B", "A", "A"],
                                seed=[0, 0, 1, 0], ae=[1.0, 2.0, 3.0, 4.0]))
    m = S.score_matrix(per_run, "ae")
    assert m["ppo"].shape == (2, 2) and np.isnan(m["ppo"][1, 1]) and m["ppo"][0, 1] == 2.0
    assert m["dreamer"].shape == (1, 2) and np.isnan(m["dreamer"][0, 1])
    with pytest.raises(ValueError, match="duplicate"):
        S.score_matrix(pd.concat([per_run, per_run]), "ae")
    with pytest.raises(ValueError, match="'nope'"):
        S.score_matrix(per_run, "nope")


# ---------------------------------------------------------------------------------------------- no CI under 3 runs


def test_no_interval_over_fewer_than_three_runs():
    two = S.aggregate({"a": [1.0, 2.0]}, ("iqm", "mean"), reps=REPS)
    assert list(two["estimate"]) == [1.5, 1.5] and two["ci_low"].isna().all() and two["ci_high"].isna().all()
    assert list(two["n_runs"]) == [2, 2]
    three = S.aggregate({"a": [1.0, 2.0, 3.0]}, "mean", reps=REPS)
    assert three["ci_low"].notna().all() and three["ci_low"].iloc[0] <= 2.0 <= three["ci_high"].iloc[0]
    assert S.aggregate({"a": [1.0, 2.0]}, "mean", reps=REPS, min_runs=2)["ci_low"].notna().all()
    # one side short is enough to withhold the interval of a comparison
    p = S.probability_of_improvement(np.array([[2.0], [3.0]]), np.array([[1.0], [0.0], [1.5]]), reps=REPS)
    assert p["estimate"] == 1.0 and np.isnan(p["ci_low"]) and np.isnan(p["ci_high"])
    assert (p["n_x"], p["n_y"]) == (2, 3)
    curve = S.iqm_curve({"a": np.ones((2, 4))}, reps=REPS)
    assert (curve["estimate"] == 1.0).all() and curve["ci_low"].isna().all()
    prof = S.performance_profile({"a": np.array([0.2, 0.8])}, [0.5], reps=REPS)
    assert prof["estimate"].iloc[0] == 0.5 and prof["ci_low"].isna().all()
    with pytest.raises(ValueError, match="min_runs"):
        S.aggregate({"a": [1.0, 2.0, 3.0]}, reps=REPS, min_runs=0)


def test_format_ci():
    assert S.format_ci(0.91234, 0.88, 0.94, 5) == "0.912 [0.88, 0.94] (n=5)"
    assert S.format_ci(0.91234, 0.88, 0.94, 2) == "0.912 (n=2, no CI)"  # bounds given but too few runs
    assert S.format_ci(0.91234, float("nan"), float("nan"), 5) == "0.912 (n=5, no CI)"
    assert S.format_ci(float("nan"), n=5) == "undefined (n=5)"
    assert S.format_ci(float("nan"), n=0) == "— (n=0)"
    assert S.format_ci(1234567.0, 1e6, 2e6, 4, digits=2) == "1.2e+06 [1e+06, 2e+06] (n=4)"
    row = S.aggregate({"a": [1.0, 2.0]}, "mean", reps=REPS).iloc[0]
    assert S.format_ci(row) == "1.5 (n=2, no CI)"
    poi = dict(estimate=0.75, ci_low=0.6, ci_high=0.9, n_x=4, n_y=2)
    assert S.format_ci(poi) == "0.75 (n=4 vs 2, no CI)"
    assert S.format_ci(dict(poi, n_y=5)) == "0.75 [0.6, 0.9] (n=4 vs 5)"
    with pytest.raises(ValueError, match="needs n"):
        S.format_ci(0.5, 0.4, 0.6)


def test_rate_wilson_interval():
    five = S.rate([True] * 5)
    assert five["estimate"] == 1.0 and five["n_runs"] == 5 and five["successes"] == 5
    # Wilson 95% for 5/5: [0.5655, 1]; for 2/4: [0.150, 0.850]; for 0/3: [0, 0.5615]
    assert five["ci_low"] == pytest.approx(0.5655, abs=1e-3) and five["ci_high"] == 1.0
    half = S.rate([True, False, True, False])
    assert (half["ci_low"], half["ci_high"]) == (pytest.approx(0.150, abs=1e-3), pytest.approx(0.850, abs=1e-3))
    none = S.rate([False] * 3)
    assert none["ci_low"] == 0.0 and none["ci_high"] == pytest.approx(0.5615, abs=1e-3)
    # undefined outcomes are not counted; two runs give no interval
    two = S.rate([True, None, np.nan, False])
    assert two["n_runs"] == 2 and two["estimate"] == 0.5 and np.isnan(two["ci_low"])
    assert np.isnan(S.rate([])["estimate"])
    with pytest.raises(ValueError, match="booleans"):
        S.rate(["yes", True, False])


# ---------------------------------------------------------------------------------------------- conditioning


def poi_table():
    """LavaProof-like: two PPO runs that never learned the source score highest on Tr-AUC's target term."""
    return pd.DataFrame(dict(
        agent=["ppo"] * 5 + ["noisy"] * 5, novelty="A", seed=list(range(5)) * 2,
        converged_source=[True, True, True, False, False] + [True] * 5,
        converged_target=[True, True, False, True, True] + [True, True, True, True, False],
        transfer_auc=[0.5, 0.6, 0.7, 0.95, 0.95] + [0.65] * 5,
        adaptive_efficiency=[100.0, 200.0, np.nan, 10.0, 10.0] + [150.0, 150.0, 150.0, 150.0, np.nan]))


def test_probability_of_improvement_over_conditions_on_the_first_task():
    per_run = poi_table()
    got = S.probability_of_improvement_over(per_run, reps=REPS)
    assert len(got) == 1
    r = got.iloc[0]
    # over runs that converged on the first task, each noisy 0.65 beats 2 of PPO's 3 (0.5, 0.6, not 0.7)
    assert r["estimate"] == pytest.approx(2 / 3) and (r["n_x"], r["n_y"]) == (5, 3)
    assert (r["runs_x"], r["runs_y"]) == (5, 5) and r["conditioned_on"] == "runs that converged on the first task"
    assert r["ci_low"] <= r["estimate"] <= r["ci_high"]
    # unconditioned, PPO's two source failures (0.95) turn it around: 2/5
    raw = S.probability_of_improvement_over(per_run, on=None, reps=REPS).iloc[0]
    assert raw["estimate"] == pytest.approx(2 / 5) and raw["conditioned_on"] == "all runs"
    # adaptive efficiency: both tasks, lower is better, undefined (nan) runs left out. PPO keeps 100, 200; noisy
    # keeps 150 x 4: each beats one of two -> 1/2; PPO has 2 runs, so no interval
    ae = S.probability_of_improvement_over(per_run, "adaptive_efficiency", reps=REPS).iloc[0]
    assert ae["estimate"] == pytest.approx(0.5) and (ae["n_x"], ae["n_y"]) == (4, 2) and np.isnan(ae["ci_low"])
    assert ae["conditioned_on"] == "runs that converged on both tasks"
    # the direction can be given for metrics the library does not know
    per_run["custom"] = per_run["transfer_auc"]
    assert S.probability_of_improvement_over(per_run, "custom", on="source", higher_is_better=True,
                                             reps=REPS)["estimate"].iloc[0] == pytest.approx(2 / 3)


def test_probability_of_improvement_over_with_the_score_interval():
    # the ledgers read Newcombe's score interval (trustworthy from 5 runs per side; the bootstrap from 20), and
    # every row names the interval it carries so that the verdict rule knows its minimum n
    per_run = poi_table()
    boot = S.probability_of_improvement_over(per_run, reps=REPS).iloc[0]
    score = S.probability_of_improvement_over(per_run, interval="score").iloc[0]
    assert boot["interval"] == "poi_bootstrap" and score["interval"] == "poi_score"
    assert score["estimate"] == boot["estimate"] and (score["n_x"], score["n_y"]) == (5, 3)
    direct = S.poi_score_interval(np.full(5, 0.65), np.array([0.5, 0.6, 0.7]))
    assert (score["ci_low"], score["ci_high"]) == (direct["ci_low"], direct["ci_high"])
    with pytest.raises(ValueError, match="interval must be one of"):
        S.probability_of_improvement_over(per_run, interval="exact")


def test_rate_difference_is_newcombes_interval_over_outcomes():
    d = S.rate_difference([True, False, None, True], [False, False, False])
    assert (d["successes_x"], d["n_x"], d["successes_y"], d["n_y"]) == (2, 3, 0, 3)
    ref = S.newcombe_difference(2, 3, 0, 3)
    assert d["estimate"] == pytest.approx(2 / 3) and (d["ci_low"], d["ci_high"]) == (ref["ci_low"], ref["ci_high"])
    assert d["interval"] == "newcombe"
    empty = S.rate_difference([], [True])
    assert np.isnan(empty["estimate"]) and (empty["n_x"], empty["n_y"]) == (0, 1)
    with pytest.raises(ValueError, match="booleans"):
        S.rate_difference([0.5], [True])


def test_range_difference_takes_the_same_methods_on_every_task():
    first = {"barrier": {"a": [0.1, 0.2, 0.3], "b": [0.8, 0.9, 1.0]}}
    second = {"delta": {"a": [0.5, 0.5, 0.6], "b": [0.6, 0.7, 0.7]}}
    got = S.range_difference(first, second, reps=REPS)
    # the IQM of 3 runs trims none of them (int(0.25 * 3) = 0), so it is their mean: ranges 0.9 - 0.2 = 0.7 and
    # 2/3 - 8/15 = 2/15
    assert got["estimate"] == pytest.approx(0.7 - 2 / 15) and got["n_runs"] == 3 and got["methods"] == ["a", "b"]
    assert got["ci_low"] <= got["estimate"] <= got["ci_high"] and got["interval"] == "iqm_bootstrap"
    assert S.range_difference(first, second, reps=REPS) == got  # seeded
    # a range over more methods is wider by itself: a task with another set of methods is refused
    with pytest.raises(ValueError, match="same methods"):
        S.range_difference(first, {"delta": {**second["delta"], "c": [0.0, 0.0, 0.0]}}, reps=REPS)
    with pytest.raises(ValueError, match="two methods"):
        S.range_difference({"t": {"a": [1.0]}}, {"u": {"a": [1.0]}}, reps=REPS)


def test_probability_of_improvement_over_bad_input():
    per_run = poi_table()
    with pytest.raises(ValueError, match="no convergence filter for 'resilience'"):
        S.probability_of_improvement_over(per_run.assign(resilience=0.0), "resilience", reps=REPS)
    with pytest.raises(ValueError, match="direction of 'custom'"):
        S.probability_of_improvement_over(per_run.assign(custom=0.0), "custom", on=None, reps=REPS)
    with pytest.raises(ValueError, match="baseline 'dqn'"):
        S.probability_of_improvement_over(per_run, baseline="dqn", reps=REPS)
    with pytest.raises(ValueError, match="on must be"):
        S.probability_of_improvement_over(per_run, on="first", reps=REPS)
    with pytest.raises(ValueError, match="'nope'"):
        S.probability_of_improvement_over(per_run, "nope", reps=REPS)
    # a side with no run left: no estimate
    none_left = per_run.assign(converged_source=[False] * 5 + [True] * 5)
    assert np.isnan(S.probability_of_improvement_over(none_left, reps=REPS)["estimate"].iloc[0])


def test_conditioning_label():
    assert S.conditioning_label() == "runs that converged on the first task"
    assert S.conditioning_label(("target", "source")) == "runs that converged on both tasks"
    assert S.conditioning_label("thesis", "adaptive_efficiency") == "runs that converged on both tasks"
    assert S.conditioning_label(None) == "all runs"


def test_shortcut_discovery_rate_reads_source_converged_runs():
    # 3 runs learned the old path and never beat it; the 2 that discovered the shortcut never learned the source
    per_run = pd.DataFrame(dict(
        novelty="LavaProof", agent=["ppo"] * 5 + ["diayn"] * 4, seed=list(range(5)) + list(range(4)),
        converged_source=[True, True, True, False, False] + [True] * 4,
        shortcut_discovered=[False, False, False, True, True] + [True, True, True, None],
        steps_to_shortcut=[np.nan] * 3 + [500.0, 700.0] + [100.0, 200.0, 300.0, np.nan]))
    got = S.shortcut_discovery_rate(per_run, reps=REPS).set_index("agent")
    ppo, diayn = got.loc["ppo"], got.loc["diayn"]
    assert (ppo["runs"], ppo["n_runs"], ppo["discovered"]) == (5, 3, 0)
    assert ppo["estimate"] == 0.0 and ppo["ci_high"] == pytest.approx(0.5615, abs=1e-3)  # Wilson 0/3
    assert np.isnan(ppo["steps_iqm"]) and ppo["conditioned_on"] == "runs that converged on the first task"
    # diayn: the undefined run is not counted: 3 of 3, steps IQM of 100, 200, 300
    assert (diayn["n_runs"], diayn["discovered"], diayn["estimate"]) == (3, 3, 1.0)
    assert diayn["steps_iqm"] == pytest.approx(200.0) and diayn["steps_ci_low"] <= 200 <= diayn["steps_ci_high"]
    raw = S.shortcut_discovery_rate(per_run, on=None, reps=REPS).set_index("agent").loc["ppo"]
    assert raw["estimate"] == pytest.approx(2 / 5) and raw["steps_iqm"] == pytest.approx(600.0)
    assert np.isnan(raw["steps_ci_low"])  # two discovering runs: no interval
    with pytest.raises(ValueError, match="shortcut_discovered"):
        S.shortcut_discovery_rate(per_run.drop(columns="shortcut_discovered"))


def test_shortcut_discovery_rate_of_a_group_with_no_source_converged_run_is_empty_not_an_error():
    # DreamerV2 on LavaProof at small scale: none of its runs learned the old path, so nothing is counted
    per_run = pd.DataFrame(dict(
        novelty="LavaProof", agent=["ppo"] * 3 + ["dreamerv2"] * 2, seed=[0, 1, 2, 0, 1],
        converged_source=[True, True, True, False, False], shortcut_discovered=[False, True, False, None, True],
        steps_to_shortcut=[np.nan, 300.0, np.nan, np.nan, 900.0]))
    got = S.shortcut_discovery_rate(per_run, reps=REPS).set_index("agent")
    dv = got.loc["dreamerv2"]
    assert (dv["runs"], dv["n_runs"], dv["discovered"]) == (2, 0, 0)
    assert np.isnan(dv["estimate"]) and np.isnan(dv["steps_iqm"])
    assert got.loc["ppo", "discovered"] == 1


def test_adaptive_frequency_from_per_run_table():
    per_run = pd.DataFrame(dict(
        novelty=["LavaProof"] * 4 + ["DoorKeyChange"] * 4, agent="ppo", seed=list(range(4)) * 2,
        converged_source=[True, True, True, False, True, True, True, True],
        converged_target=[True, True, True, True, True, False, True, None],
        old_solution_converged=[True, True, True, False, False, False, False, True]))
    got = S.adaptive_frequency(per_run).set_index("novelty")
    # LavaProof: every source-converged run's old path already passes the bar: nothing is counted
    lp = got.loc["LavaProof"]
    assert (lp["runs"], lp["converged_source"], lp["old_solution"], lp["n_runs"]) == (4, 3, 3, 0)
    assert np.isnan(lp["estimate"])
    # DoorKeyChange: the seed-3 run (old solution passes, target unknown) is left out: 2 of 3 adapted
    dk = got.loc["DoorKeyChange"]
    assert (dk["n_runs"], dk["estimate"]) == (3, pytest.approx(2 / 3)) and dk["ci_low"] < 2 / 3 < dk["ci_high"]
    assert dk["successes"] == 2 and lp["successes"] == 0  # the count a ledger states ("2 of 3")
    measured = S.adaptive_frequency(per_run[per_run["novelty"] == "LavaProof"], old_solution="measure")
    assert measured["estimate"].iloc[0] == 1.0 and measured["n_runs"].iloc[0] == 3
    with pytest.raises(ValueError, match="'converged_target' must be boolean"):
        S.adaptive_frequency(per_run, old_solution="measure")
    with pytest.raises(ValueError, match="old_solution"):
        S.adaptive_frequency(per_run, old_solution="skip")


@pytest.mark.parametrize("shape", [(1, 1), (2, 1), (3, 1), (5, 4), (7, 3), (10, 5), (13,)])
def test_iqm_is_rliables_bit_for_bit(shape):
    rng = np.random.default_rng(sum(shape))
    for scores in (rng.normal(size=shape), rng.integers(0, 3, size=shape),  # ties
                   np.round(rng.random(size=shape), 1), rng.exponential(size=shape) * 1e5):
        assert S.iqm(scores) == rly_metrics.aggregate_iqm(scores)
    assert np.isnan(S.iqm(np.array([[1.0], [np.nan], [2.0]])))
    assert np.isnan(rly_metrics.aggregate_iqm(np.array([[1.0], [np.nan], [2.0]])))


@pytest.mark.parametrize("shape", [(1, 4), (2, 3), (3, 5), (5, 101), (7, 3, 6), (10, 2, 9)])
def test_iqm_per_point_is_scipys_trim_mean_bit_for_bit(shape):
    rng = np.random.default_rng(sum(shape))
    for curves in (rng.normal(size=shape), rng.integers(0, 3, size=shape),  # ties
                   np.round(rng.random(size=shape), 1), rng.exponential(size=shape) * 1e5):
        expected = trim_mean(curves.reshape(-1, shape[-1]), 0.25, axis=0)
        assert np.array_equal(S.iqm_per_point(curves), expected)



# ------------------------------------------------------------------------ the bootstrap is rliable's, bit for bit
def _rliable_interval(arrays, func, reps, confidence, seed=0):
    with S._seeded(seed):
        _, interval = rly.get_interval_estimates({"a": arrays[0] if len(arrays) == 1 else list(arrays)}, func,
                                                 reps=reps, confidence_interval_size=confidence)
    return interval["a"]


def _score_cases(shape, seed):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=shape), rng.integers(0, 3, size=shape).astype(float),  # ties
            np.round(rng.random(size=shape), 1), rng.exponential(size=shape) * 1e5)


# reps around the block size (a block boundary must not change the stream); one run (every resample the same)
@pytest.mark.parametrize("reps,confidence", [(1, 0.95), (499, 0.95), (500, 0.9), (1234, 0.95)])
@pytest.mark.parametrize("shape", [(1, 1), (3, 1), (10, 3), (25, 11)])
def test_aggregate_intervals_are_rliables_bit_for_bit(shape, reps, confidence):
    metrics = tuple(S.METRICS)
    for scores in _score_cases(shape, sum(shape) + reps):
        ours = S.aggregate({"a": scores}, metrics=metrics, reps=reps, confidence=confidence, min_runs=1)
        theirs = _rliable_interval([scores], lambda x: np.array([S.METRICS[m](x) for m in metrics]), reps, confidence)
        assert np.array_equal(ours[["ci_low", "ci_high"]].to_numpy().T, theirs)
        assert list(ours["estimate"]) == [S.METRICS[m](scores) for m in metrics]


@pytest.mark.parametrize("reps", [1, 700])
@pytest.mark.parametrize("shapes", [((1, 1), (4, 1)), ((5, 3), (5, 3)), ((12, 2), (3, 2)), ((3, 4), (20, 4))])
def test_probability_of_improvement_intervals_are_rliables_bit_for_bit(shapes, reps):
    for x, y in zip(_score_cases(shapes[0], reps), _score_cases(shapes[1], reps + 1)):
        ours = S.probability_of_improvement(x, y, reps=reps, min_runs=1)
        theirs = _rliable_interval([x, y], lambda a, b: np.array([S._poi(a, b)]), reps, 0.95)
        assert [ours["ci_low"], ours["ci_high"]] == list(theirs[:, 0])
        assert ours["estimate"] == pytest.approx(rly_metrics.probability_of_improvement(x, y), abs=1e-12)


@pytest.mark.parametrize("reps", [1, 777])
@pytest.mark.parametrize("shape", [(1, 8), (4, 8), (10, 2, 9)])
def test_iqm_curve_intervals_are_rliables_bit_for_bit(shape, reps):
    for curves in _score_cases(shape, reps):
        ours = S.iqm_curve({"a": curves}, reps=reps, min_runs=1)
        arr = curves if curves.ndim == 3 else curves[:, None, :]
        theirs = _rliable_interval([arr], S.iqm_per_point, reps, 0.95)
        assert np.array_equal(ours[["ci_low", "ci_high"]].to_numpy().T, theirs)


@pytest.mark.parametrize("use_score_distribution", [True, False])
@pytest.mark.parametrize("shape", [(1, 3), (9, 4)])
def test_profile_intervals_are_rliables_bit_for_bit_at_any_block(shape, use_score_distribution):
    taus = np.linspace(0, 1, 11)
    for scores in _score_cases(shape, 5)[1:3]:  # values on the taus: the strict comparison is exercised
        df = S.performance_profile({"a": scores}, taus, reps=1001, use_score_distribution=use_score_distribution,
                                   min_runs=1)
        with S._seeded(0):
            _, cis = rly.create_performance_profile({"a": scores}, taus, reps=1001,
                                                    use_score_distribution=use_score_distribution)
        assert np.array_equal(df[["ci_low", "ci_high"]].to_numpy().T, cis["a"])


def test_other_bootstrap_methods_still_go_through_rliable(scores):
    ours = S.aggregate(scores, metrics=("iqm",), reps=REPS, method="basic")
    for algo, row in ours.set_index("algorithm").iterrows():
        with S._seeded(0):
            _, interval = rly.get_interval_estimates({algo: scores[algo]}, lambda x: np.array([S.iqm(x)]),
                                                     method="basic", reps=REPS)
        assert (row["ci_low"], row["ci_high"]) == tuple(interval[algo][:, 0])
