"""Kendall's τ between our per-agent aggregates and a fixed reference (stats.kendall_tau_to_reference): its contract,
and whether its bootstrap interval holds at the project's n.

Coverage, in the style of otta_lib.coverage: synthetic studies of ``k`` agents with ``n`` runs each, every agent's
runs its true location plus noise from one location family (normal, or a mixture with failed runs), so each agent's
population IQM is its location plus a constant and the true τ is Kendall's τ-b of the locations against the
reference, known exactly. The locations are equally spaced with the spread (their standard deviation, in units of a
run's) this project's data show: between-agent over within-agent spread of 0.3 to 1 on Tr-AUC and convergence
efficiency, 3 on LavaProof's Tr-AUC. The references are orders whose τ with the locations is about 0, 0.5 and 1.

What it pins: at 3 and 5 runs per agent (the notebook's) the nominal 95% percentile interval covers the true τ in
far fewer than 90% of studies wherever the agreement is real, and at this spread it does not reach 90% even at 30
runs; so ``stats.KENDALL_TAU_MIN_RUNS`` is ``None``. Where the true τ is 0 it does cover (so an interval excluding 0
is not often a false alarm), and the exact p-value of τ = 0 is what answers "could chance give this τ".
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
import pytest
from scipy.stats import kendalltau

from otta_lib import coverage as C
from otta_lib import stats as S

REPS = 300


def runs_of(locations, n=5, seed=0):
    rng = np.random.default_rng(seed)
    return {f"a{i}": rng.normal(mu, 1.0, n) for i, mu in enumerate(locations)}


# -- the contract ----------------------------------------------------------------------------------------------------


def test_estimate_is_scipys_tau_b_of_the_iqms_and_the_interval_holds_it():
    ours = runs_of(np.linspace(0, 3, 9))
    ref = {f"a{i}": float(v) for i, v in enumerate([0, 2, 1, 3, 5, 4, 6, 8, 7])}
    r = S.kendall_tau_to_reference(ours, ref, reps=REPS)
    x = [S.iqm(ours[a]) for a in sorted(ours)]
    expected = kendalltau(x, [ref[a] for a in sorted(ours)], method="exact")
    assert r["estimate"] == pytest.approx(expected.statistic)
    assert r["p_value_unrelated"] == pytest.approx(expected.pvalue) and r["p_exact"]
    assert -1 <= r["ci_low"] <= r["ci_high"] <= 1
    assert (r["n_agents"], r["n_runs"], r["dropped"], r["why"]) == (9, 5, (), "")
    assert r["interval"] == "kendall_tau_bootstrap"
    mean = S.kendall_tau_to_reference(ours, ref, aggregate="mean", reps=REPS)
    assert mean["estimate"] == pytest.approx(kendalltau([ours[a].mean() for a in sorted(ours)],
                                                        [ref[a] for a in sorted(ours)]).statistic)


def test_tau_b_kernel_is_scipys_with_ties():
    rng = np.random.default_rng(3)
    for _ in range(300):
        k = int(rng.integers(3, 12))
        x, y = rng.integers(0, 4, k).astype(float), rng.integers(0, 4, k).astype(float)
        got, want = S._tau_b_along(x, y), kendalltau(x, y).statistic
        assert (np.isnan(got) and np.isnan(want)) or got == pytest.approx(want)


def test_agents_missing_on_either_side_are_dropped_and_counted():
    ours = runs_of(np.linspace(0, 3, 6))
    ours["only_ours"] = np.array([1.0, 2.0, 3.0])
    ours["no_runs"] = np.array([])
    ours["all_nan"] = np.array([np.nan, np.nan, np.nan])
    ref = {f"a{i}": float(i) for i in range(6)} | {"only_ref": 1.0, "nan_ref": math.nan, "no_runs": 2.0,
                                                   "all_nan": 3.0}
    ours["nan_ref"] = np.array([1.0, 2.0, 3.0])
    r = S.kendall_tau_to_reference(ours, ref, reps=REPS)
    assert r["n_agents"] == 6 and r["agents"] == tuple(f"a{i}" for i in range(6))
    assert r["dropped"] == ("all_nan", "nan_ref", "no_runs", "only_ours", "only_ref")
    same = S.kendall_tau_to_reference({a: ours[a] for a in r["agents"]}, ref, reps=REPS)
    assert {k: same[k] for k in ("estimate", "ci_low", "ci_high")} == {k: r[k] for k in ("estimate", "ci_low", "ci_high")}


def test_nan_runs_are_left_out_or_rejected():
    ours = runs_of(np.linspace(0, 3, 5), n=4)
    with_nan = {**ours, "a0": np.append(ours["a0"], np.nan)}
    ref = {a: float(i) for i, a in enumerate(sorted(ours))}
    assert S.kendall_tau_to_reference(with_nan, ref, reps=REPS) == S.kendall_tau_to_reference(ours, ref, reps=REPS)
    with pytest.raises(ValueError, match="'a0'.*NaN in 1 of 5"):
        S.kendall_tau_to_reference(with_nan, ref, nan_policy="raise")


def test_fewer_than_three_agents_or_no_order_gives_nan_and_says_why():
    ours = runs_of([0.0, 1.0, 2.0])
    r = S.kendall_tau_to_reference(ours, {"a0": 0.0, "a1": 1.0}, reps=REPS)
    assert math.isnan(r["estimate"]) and math.isnan(r["ci_low"]) and r["n_agents"] == 2
    assert "at least 3" in r["why"]
    flat = S.kendall_tau_to_reference(ours, {"a0": 1.0, "a1": 1.0, "a2": 1.0}, reps=REPS)
    assert math.isnan(flat["estimate"]) and "reference's values tie every agent" in flat["why"]
    four = S.kendall_tau_to_reference(runs_of([0.0, 1.0, 2.0, 3.0]), {f"a{i}": float(i) for i in range(4)},
                                      min_agents=5, reps=REPS)
    assert math.isnan(four["estimate"]) and "at least 5" in four["why"]


def test_an_agent_with_fewer_than_min_runs_gives_the_estimate_without_an_interval():
    ours = runs_of(np.linspace(0, 3, 6))
    ours["a2"] = ours["a2"][:2]
    ref = {f"a{i}": float(i) for i in range(6)}
    r = S.kendall_tau_to_reference(ours, ref, reps=REPS)
    assert np.isfinite(r["estimate"]) and np.isfinite(r["p_value_unrelated"])
    assert math.isnan(r["ci_low"]) and math.isnan(r["ci_high"]) and r["n_runs"] == 2
    assert r["why"] == "no CI: fewer than 3 runs for a2"
    assert np.isfinite(S.kendall_tau_to_reference(ours, ref, min_runs=2, reps=REPS)["ci_low"])


def test_ties_in_the_reference_use_tau_b_and_a_permutation_test_over_every_pairing():
    ours = runs_of(np.linspace(0, 3, 7))
    ref = {"a0": 0.0, "a1": 0.0, "a2": 1.0, "a3": 1.0, "a4": 2.0, "a5": 3.0, "a6": 3.0}  # the thesis printing one number twice
    r = S.kendall_tau_to_reference(ours, ref, reps=REPS, alternative="greater")
    x = np.array([S.iqm(ours[a]) for a in sorted(ours)])
    y = np.array([ref[a] for a in sorted(ours)])
    assert r["estimate"] == pytest.approx(kendalltau(x, y).statistic)
    # 7! = 5,040 pairings, fewer than the default resamples: exact (and within memory: one side permuted, not both),
    # here by brute force
    null = S._tau_b_along(x[np.array(list(itertools.permutations(range(7))))], y)
    assert r["p_exact"] and r["p_value_unrelated"] == pytest.approx(np.mean(null >= r["estimate"] - 1e-12))
    mc = S.kendall_tau_to_reference(ours, ref, reps=REPS, alternative="greater", resamples=500)
    assert not mc["p_exact"] and mc["p_value_unrelated"] == pytest.approx(r["p_value_unrelated"], abs=0.06)


def test_seeded_independent_of_dict_order_and_leaves_numpys_global_generator_alone():
    ours = runs_of(np.linspace(0, 2, 8))
    ref = {f"a{i}": float((3 * i) % 8) for i in range(8)}
    np.random.seed(5)
    expected = np.random.rand(2)
    np.random.seed(5)
    a = S.kendall_tau_to_reference(ours, ref, reps=REPS, seed=1)
    assert np.array_equal(np.random.rand(2), expected)
    b = S.kendall_tau_to_reference(dict(reversed(list(ours.items()))), pd.Series(ref), reps=REPS, seed=1)
    assert a == b


@pytest.mark.parametrize("kwargs, words", [
    (dict(ours=[1, 2, 3]), "ours must be a non-empty dict"),
    (dict(ours={}), "ours must be a non-empty dict"),
    (dict(reference=[1, 2]), "reference must be a non-empty dict"),
    (dict(reference={"a0": "high"}), r"reference\['a0'\] must be a number"),
    (dict(reference={"a0": True}), r"reference\['a0'\] must be a number"),
    (dict(reference={"a0": math.inf}), r"reference\['a0'\] is infinite"),
    (dict(ours={"a0": [[1.0, 2.0], [3.0, 4.0]]}), r"'a0' must be one value per run"),
    (dict(ours={"a0": ["x"]}), "runs of 'a0' are not numeric"),
    (dict(ours={"a0": [1.0, math.inf]}), "runs of 'a0' contain infinite values"),
    (dict(aggregate="median"), r"aggregate must be one of \['iqm', 'mean'\], got 'median'"),
    (dict(reps=0), "reps must be a positive integer"),
    (dict(seed=-1), "seed must be an integer"),
    (dict(confidence=1.5), "confidence must be a number in"),
    (dict(min_runs=0), "min_runs must be a positive integer"),
    (dict(min_agents=2), "min_agents must be an integer >= 3"),
    (dict(nan_policy="drop"), "nan_policy must be 'raise' or 'omit'"),
    (dict(alternative="bigger"), "alternative must be one of"),
    (dict(resamples=0), "resamples must be a positive integer"),
])
def test_bad_input_is_a_value_error_naming_it(kwargs, words):
    args = dict(ours=runs_of([0.0, 1.0, 2.0]), reference={"a0": 0.0, "a1": 1.0, "a2": 2.0}) | kwargs
    with pytest.raises(ValueError, match=words):
        S.kendall_tau_to_reference(args.pop("ours"), args.pop("reference"), **args)


# -- coverage at the project's n -------------------------------------------------------------------------------------


def reference_with_tau(k: int, target: float) -> np.ndarray:
    """A fixed order of ``k`` agents whose τ with ``0, 1, ..., k-1`` is the closest to ``target`` of a seeded
    search (the identity for 1)."""
    base = np.arange(k, dtype=float)
    if target >= 1:
        return base
    rng = np.random.default_rng(0)
    best = min((rng.permutation(k).astype(float) for _ in range(2000)),
               key=lambda p: abs(float(S._tau_b_along(base, p)) - target))
    return best


def noise(family: str, rng: np.random.Generator, shape) -> np.ndarray:
    if family == "normal":
        return rng.normal(0.0, 1.0, shape)
    # runs that fail (20%) score 4 standard deviations below those that learned, as a never-converged run does
    return np.where(rng.random(shape) < 0.2, rng.normal(-4.0, 1.0, shape), rng.normal(0.0, 1.0, shape))


def bootstrap_studies(runs: np.ndarray, y: np.ndarray, reps: int, rng: np.random.Generator, confidence=0.95):
    """stats.kendall_tau_to_reference's interval for every study of ``runs`` (``(studies, agents, n)``, agents in
    sorted order) at once: the same draws per agent from ``rng``, the same IQM kernel, τ-b and percentiles."""
    studies, k, n = runs.shape
    rows = np.arange(studies)[:, None, None]
    boot = np.stack([S._iqm_of_each(runs[rows, a, rng.integers(n, size=(studies, reps, n))].reshape(-1, n))
                     .reshape(studies, reps) for a in range(k)], axis=-1)
    taus = S._tau_b_along(boot, y)
    alpha = (1 - confidence) / 2
    return np.percentile(taus, [100 * alpha, 100 * (1 - alpha)], axis=1)


def test_the_simulated_interval_is_stats_kendall_tau_to_reference_for_one_study():
    runs = np.random.default_rng(1).normal(0, 1, (1, 9, 4)) + np.linspace(0, 1, 9)[None, :, None]
    y = reference_with_tau(9, 0.5)
    low, high = bootstrap_studies(runs, y, REPS, np.random.default_rng(7))
    r = S.kendall_tau_to_reference({f"a{i}": runs[0, i] for i in range(9)}, {f"a{i}": y[i] for i in range(9)},
                                   reps=REPS, seed=7)
    assert (low[0], high[0]) == (r["ci_low"], r["ci_high"])


def coverage_table(processes, ns, *, studies, reps, seed=12345) -> pd.DataFrame:
    rows = []
    for (family, spread, target, k) in processes:
        locations = np.linspace(-1, 1, k) / np.linspace(-1, 1, k).std() * spread
        y = reference_with_tau(k, target)
        truth = float(S._tau_b_along(locations, y))
        for n in ns:
            rng = np.random.default_rng([seed, k, n, int(100 * spread), int(100 * target) + 100, len(family)])
            runs = locations[None, :, None] + noise(family, rng, (studies, k, n))
            low, high = bootstrap_studies(runs, y, reps, rng)
            rows.append(dict(interval="kendall_tau_bootstrap", process=f"{family}(spread={spread}, tau={truth:.2f}, "
                             f"agents={k})", truth=truth, n=n, coverage=float(np.mean((low <= truth) & (truth <= high)))))
    return pd.DataFrame(rows)


#: (run noise, spread of the agents' true locations in run standard deviations, target τ, agents)
AGREEING = [("normal", 1.0, 0.5, 8), ("failure", 1.0, 0.5, 11), ("normal", 0.35, 0.5, 11), ("normal", 3.0, 1.0, 11),
            ("normal", 0.35, 1.0, 11)]
UNRELATED = [("normal", 1.0, 0.0, 8), ("failure", 0.35, 0.0, 11)]


def test_the_percentile_interval_is_not_trustworthy_at_the_notebooks_n_nor_at_30_runs():
    studies = 200
    table = coverage_table(AGREEING, ns=(3, 5, 30), studies=studies, reps=500)
    worst = table.groupby("n")["coverage"].min()
    slack = 3 * math.sqrt(C.TRUSTWORTHY * (1 - C.TRUSTWORTHY) / studies)
    # far below 90% at 3 and 5 runs per agent, beyond Monte Carlo error
    assert worst[3] < C.TRUSTWORTHY - slack and worst[5] < C.TRUSTWORTHY - slack, table
    # where the agents' true aggregates are 0.35 run-sd apart in spread, 30 runs still miss a τ of 1
    assert worst[30] < C.TRUSTWORTHY - slack, table
    assert C.minimum_trustworthy_n(table)["kendall_tau_bootstrap"] is S.KENDALL_TAU_MIN_RUNS is None
    # the estimate is pulled towards 0 and the bootstrap, resampling the same few runs, does not undo it: at 3 runs
    # even well-separated agents (spread 3) miss τ = 1 in over a quarter of studies over 11 agents
    separated = table[table["process"].str.startswith("normal(spread=3.0") & (table["n"] == 3)]["coverage"]
    assert float(separated.iloc[0]) < 0.75


def test_where_the_rankings_are_unrelated_the_interval_covers_0():
    table = coverage_table(UNRELATED, ns=(5, 10), studies=200, reps=500)
    assert (table["coverage"] >= C.TRUSTWORTHY).all(), table
