"""rliable wrappers: estimates match their definitions, bootstrap CIs are deterministic for a seed and leave
numpy's global RNG alone, NaN and bad input are rejected with a clear error."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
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
