"""Aggregate per-run metrics across runs with rliable (Agarwal et al., 2021).

A small functional API over plain arrays, shaped like rliable's: scores of an algorithm are a
``(runs, tasks)`` array (a 1-D array is taken as one task); curves are ``(runs, points)`` or
``(runs, tasks, points)``. Confidence intervals are stratified-bootstrap **percentile** intervals (rliable's
default); the original thesis code instead reported the standard deviation of bootstrap draws and called it a
confidence interval, and its "IQM" took an asymmetric slice of the sorted scores. Here IQM is rliable's
``scipy.stats.trim_mean(scores, 0.25)`` over all runs and tasks.

Determinism: rliable's bootstrap draws its indices from numpy's *global* generator (``np.random.choice``),
whatever ``random_state`` it is given. Every function here seeds that generator with ``seed`` -- afresh for
each algorithm, so an algorithm's interval does not depend on which others are in the dict or their order --
and restores the caller's global state afterwards. ``reps`` is the number of bootstrap replications: 2,000
is enough for CI and the ``small`` scale, 50,000 is rliable's (and the paper's) setting.

NaN: rliable gives silently wrong intervals with NaN scores (NaN propagates through some resamples and not
others). ``nan_policy="raise"`` (default) rejects them with a ``ValueError`` naming the algorithm;
``nan_policy="omit"`` drops every *run* (row) that has a NaN in any task -- e.g. runs whose adaptive
efficiency is undefined because they never recovered -- and an algorithm left with no run is an error.
Dropping runs changes what is estimated (the metric *among runs where it is defined*): report it with the
count, which :func:`aggregate` returns in ``n_runs``.
"""

from __future__ import annotations

import contextlib
import warnings
from typing import Callable, Mapping, Sequence

import numpy as np
import pandas as pd
from rliable import library as rly
from rliable import metrics as rly_metrics

__all__ = [
    "METRICS",
    "aggregate",
    "probability_of_improvement",
    "performance_profile",
    "iqm_curve",
    "converged_runs",
    "score_matrix",
]

METRICS: dict[str, Callable[[np.ndarray], float]] = {
    "iqm": rly_metrics.aggregate_iqm,
    "mean": rly_metrics.aggregate_mean,
    "median": rly_metrics.aggregate_median,
}


# --------------------------------------------------------------------------------------------------------------
# helpers


@contextlib.contextmanager
def _seeded(seed: int):
    """Seed numpy's global RNG (which rliable uses) and give the caller's state back afterwards."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            # arch's deprecation notices (random_state/seed API churn) are not the caller's to act on
            warnings.filterwarnings("ignore", category=FutureWarning, module=r"arch(\.|$)")
            warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"arch(\.|$)")
            yield
    finally:
        np.random.set_state(state)


def _check_common(reps, seed, confidence) -> None:
    if isinstance(reps, bool) or not isinstance(reps, (int, np.integer)) or reps < 1:
        raise ValueError(f"reps must be a positive integer, got {reps!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not (0 <= seed < 2**32):
        raise ValueError(f"seed must be an integer in [0, 2**32), got {seed!r}")
    if isinstance(confidence, bool) or not isinstance(confidence, (int, float)) or not (0 < confidence < 1):
        raise ValueError(f"confidence must be a number in (0, 1), got {confidence!r}")


def _as_scores(name: str, scores, nan_policy: str, *, ndim=(1, 2)) -> np.ndarray:
    """Validate one algorithm's scores as a float array (runs, tasks[, points]), applying ``nan_policy``."""
    if nan_policy not in ("raise", "omit"):
        raise ValueError(f"nan_policy must be 'raise' or 'omit', got {nan_policy!r}")
    try:
        arr = np.asarray(scores, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"scores of {name!r} are not numeric: {err}") from None
    if arr.ndim not in ndim:
        raise ValueError(f"scores of {name!r} must have {' or '.join(map(str, ndim))} dimensions, got shape {arr.shape}")
    if arr.ndim == 1:
        arr = arr[:, None]
    if np.isinf(arr).any():
        raise ValueError(f"scores of {name!r} contain infinite values")
    bad_runs = np.isnan(arr).reshape(arr.shape[0], -1).any(axis=1)
    if bad_runs.any():
        if nan_policy == "raise":
            raise ValueError(
                f"scores of {name!r} contain NaN in {int(bad_runs.sum())} of {arr.shape[0]} runs; "
                "drop them or pass nan_policy='omit'"
            )
        arr = arr[~bad_runs]
    if arr.shape[0] == 0:
        raise ValueError(f"scores of {name!r} have no runs" + (" left after dropping NaN" if bad_runs.any() else ""))
    if arr.shape[1] == 0:
        raise ValueError(f"scores of {name!r} have no tasks")
    return arr


def _as_dict(name: str, scores) -> Mapping[str, object]:
    if not isinstance(scores, Mapping) or not scores:
        raise ValueError(f"{name} must be a non-empty dict of algorithm name -> array, got {type(scores).__name__}")
    return scores


def _poi(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's ``metrics.probability_of_improvement`` vectorised: per task U/(n_x n_y) with U the Mann-Whitney
    statistic, count(x > y) + count(x == y) / 2, averaged over tasks. Identical values (rliable special-cases
    identical samples as 0.5, which this formula also gives) at a fraction of the cost of a scipy call per task
    and resample."""
    gt = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    eq = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    return float(np.mean(gt + 0.5 * eq))


# --------------------------------------------------------------------------------------------------------------
# public API


def aggregate(
    scores: Mapping[str, np.ndarray],
    metrics: Sequence[str] = ("iqm", "mean"),
    *,
    reps: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
    method: str = "percentile",
    task_bootstrap: bool = False,
    nan_policy: str = "raise",
) -> pd.DataFrame:
    """Point estimates and stratified-bootstrap CIs of aggregate metrics, one row per (algorithm, metric).

    ``scores``: algorithm -> ``(runs, tasks)`` (or ``(runs,)``) array. ``metrics``: names from :data:`METRICS`
    (``iqm`` = 25% trimmed mean over all runs and tasks, ``mean``, ``median`` = median of per-task means).
    Returns a DataFrame with columns ``algorithm, metric, estimate, ci_low, ci_high, n_runs`` in input order.
    All metrics of one algorithm are computed on the same bootstrap resamples.
    """
    scores = _as_dict("scores", scores)
    _check_common(reps, seed, confidence)
    if isinstance(metrics, str):
        metrics = (metrics,)
    unknown = [m for m in metrics if m not in METRICS]
    if unknown or not metrics:
        raise ValueError(f"unknown metric(s) {unknown or list(metrics)}; choose from {list(METRICS)}")
    fns = [METRICS[m] for m in metrics]

    def func(x):
        return np.array([f(x) for f in fns])

    rows = []
    for algo, raw in scores.items():
        arr = _as_scores(algo, raw, nan_policy)
        with _seeded(seed):
            point, interval = rly.get_interval_estimates(
                {algo: arr}, func, method=method, task_bootstrap=task_bootstrap, reps=int(reps),
                confidence_interval_size=confidence,
            )
        for j, m in enumerate(metrics):
            rows.append(dict(algorithm=algo, metric=m, estimate=float(point[algo][j]),
                             ci_low=float(interval[algo][0, j]), ci_high=float(interval[algo][1, j]),
                             n_runs=int(arr.shape[0])))
    return pd.DataFrame(rows, columns=["algorithm", "metric", "estimate", "ci_low", "ci_high", "n_runs"])


def probability_of_improvement(
    x: np.ndarray,
    y: np.ndarray,
    *,
    reps: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
    nan_policy: str = "raise",
) -> dict:
    """P(X > Y): the probability that a random run of X scores above a random run of Y, averaged over tasks
    (Mann-Whitney U / (n_x n_y), ties counting 1/2), with a CI from resampling the runs of X and of Y
    independently within each task. ``x``: ``(runs_x, tasks)``, ``y``: ``(runs_y, tasks)``, same tasks.
    Returns ``{"estimate", "ci_low", "ci_high"}`` as floats. Note: higher *scores* are taken as better; for
    metrics where lower is better (efficiencies) pass the arguments negated.
    """
    _check_common(reps, seed, confidence)
    xa, ya = _as_scores("x", x, nan_policy), _as_scores("y", y, nan_policy)
    if xa.shape[1] != ya.shape[1]:
        raise ValueError(f"x and y must have the same number of tasks, got {xa.shape[1]} and {ya.shape[1]}")

    def func(a, b):
        return np.array([_poi(a, b)])

    with _seeded(seed):
        point, interval = rly.get_interval_estimates(
            {"x_vs_y": [xa, ya]}, func, reps=int(reps), confidence_interval_size=confidence)
    return dict(estimate=float(point["x_vs_y"][0]), ci_low=float(interval["x_vs_y"][0, 0]),
                ci_high=float(interval["x_vs_y"][1, 0]))


def performance_profile(
    scores: Mapping[str, np.ndarray],
    taus: Sequence[float] | np.ndarray,
    *,
    reps: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
    use_score_distribution: bool = True,
    nan_policy: str = "raise",
) -> pd.DataFrame:
    """Performance profiles: for each threshold ``tau``, the fraction of (run, task) scores ``> tau``
    (``use_score_distribution=False``: the fraction of tasks whose mean over runs is ``> tau``), with CIs.
    Returns a long DataFrame with columns ``algorithm, tau, estimate, ci_low, ci_high``."""
    scores = _as_dict("scores", scores)
    _check_common(reps, seed, confidence)
    tau_arr = np.asarray(taus, dtype=float).ravel()
    if tau_arr.size == 0 or not np.isfinite(tau_arr).all():
        raise ValueError(f"taus must be a non-empty sequence of finite numbers, got {taus!r}")
    frames = []
    for algo, raw in scores.items():
        arr = _as_scores(algo, raw, nan_policy)
        with _seeded(seed):
            prof, cis = rly.create_performance_profile(
                {algo: arr}, tau_arr, use_score_distribution=use_score_distribution, reps=int(reps),
                confidence_interval_size=confidence)
        frames.append(pd.DataFrame(dict(algorithm=algo, tau=tau_arr, estimate=np.asarray(prof[algo], float),
                                        ci_low=cis[algo][0], ci_high=cis[algo][1])))
    return pd.concat(frames, ignore_index=True)


def iqm_curve(
    curves: Mapping[str, np.ndarray],
    *,
    steps: Sequence[float] | np.ndarray | None = None,
    reps: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
    nan_policy: str = "raise",
) -> pd.DataFrame:
    """IQM learning curves with pointwise CIs: at each point, the IQM over all runs (and tasks), with a
    stratified-bootstrap CI resampling runs. ``curves``: algorithm -> ``(runs, points)`` or
    ``(runs, tasks, points)`` array, all sharing the same points (``steps``, default ``0..points-1``: put the
    curves on a common grid first, e.g. env steps since injection). Returns columns
    ``algorithm, step, estimate, ci_low, ci_high``."""
    curves = _as_dict("curves", curves)
    _check_common(reps, seed, confidence)
    frames = []
    for algo, raw in curves.items():
        arr = _as_scores(algo, raw, nan_policy, ndim=(2, 3))
        if arr.ndim == 2:  # (runs, points) -> (runs, 1 task, points)
            arr = arr[:, None, :]
        n_points = arr.shape[2]
        x = np.arange(n_points, dtype=float) if steps is None else np.asarray(steps, dtype=float).ravel()
        if x.size != n_points:
            raise ValueError(f"steps has {x.size} values but the curves of {algo!r} have {n_points} points")

        def func(s):
            # IQM per point over runs x tasks, vectorised (the same trim_mean rliable's aggregate_iqm uses)
            from scipy.stats import trim_mean

            return trim_mean(s.reshape(-1, s.shape[-1]), 0.25, axis=0)

        with _seeded(seed):
            point, interval = rly.get_interval_estimates(
                {algo: arr}, func, reps=int(reps), confidence_interval_size=confidence)
        frames.append(pd.DataFrame(dict(algorithm=algo, step=x, estimate=point[algo],
                                        ci_low=interval[algo][0], ci_high=interval[algo][1])))
    return pd.concat(frames, ignore_index=True)


_CONVERGED_COLUMNS = {"source": "converged_source", "target": "converged_target"}


def converged_runs(per_run: pd.DataFrame, on: str | Sequence[str] = "source") -> pd.DataFrame:
    """The thesis's convergence filter: the rows of a per-run table (e.g. ``metrics.run_summary`` rows) that
    converged on the source task (``on="source"``, used for Tr-AUC), or on both tasks
    (``on=("source", "target")``, used for adaptive efficiency). Reads the boolean columns
    ``converged_source`` / ``converged_target``; a missing or non-boolean value (``None``: a run too short to
    tell) is an error naming the column. Returns a copy."""
    if not isinstance(per_run, pd.DataFrame):
        raise TypeError(f"per_run must be a pandas.DataFrame, got {type(per_run).__name__}")
    on = (on,) if isinstance(on, str) else tuple(on)
    bad = [o for o in on if o not in _CONVERGED_COLUMNS]
    if bad or not on:
        raise ValueError(f"on must name 'source' and/or 'target', got {bad or list(on)}")
    keep = np.ones(len(per_run), dtype=bool)
    for o in on:
        col = _CONVERGED_COLUMNS[o]
        if col not in per_run.columns:
            raise ValueError(f"per-run table has no column {col!r} (compute it with otta_lib.metrics.converged)")
        values = per_run[col]
        ok = values.map(lambda v: isinstance(v, (bool, np.bool_)))
        if not ok.all():
            raise ValueError(f"column {col!r} must be boolean; {int((~ok).sum())} value(s) are not "
                             f"(e.g. {values[~ok].iloc[0]!r})")
        keep &= values.astype(bool).to_numpy()
    return per_run[keep].copy()


def score_matrix(
    per_run: pd.DataFrame,
    value: str,
    *,
    algorithm: str = "agent",
    task: str = "novelty",
    run: str = "seed",
) -> dict[str, np.ndarray]:
    """Pivot a per-run table into rliable's input: algorithm -> ``(runs, tasks)`` array of column ``value``.

    Tasks are the sorted values of ``task`` (shared by all algorithms); runs are the values of ``run`` (seed).
    Where an algorithm lacks a (run, task) cell -- e.g. after :func:`converged_runs` removed it -- the cell is
    NaN, for :func:`aggregate`'s ``nan_policy`` to reject or drop. Duplicate (algorithm, task, run) rows are an
    error."""
    for col in (value, algorithm, task, run):
        if col not in per_run.columns:
            raise ValueError(f"per-run table has no column {col!r}")
    dup = per_run.duplicated([algorithm, task, run])
    if dup.any():
        raise ValueError(f"per-run table has {int(dup.sum())} duplicate ({algorithm}, {task}, {run}) row(s)")
    tasks = sorted(per_run[task].unique())
    out = {}
    for algo, g in per_run.groupby(algorithm, sort=False):
        wide = g.pivot(index=run, columns=task, values=value).reindex(columns=tasks)
        out[algo] = wide.to_numpy(dtype=float)
    return out
