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

No interval over fewer than ``min_runs`` (default :data:`MIN_RUNS` = 3) runs: a bootstrap over one or two runs
resamples the same few values and gives an interval that looks precise and means nothing. Every function here
still returns the point estimate but gives ``nan`` bounds below that count (for a comparison: when either
side has fewer); :func:`format_ci` prints such a cell as ``"0.91 (n=2, no CI)"``, and
:func:`otta_lib.verdicts.verdict` reads it as "not testable at this scale".

Small n: the percentile bootstrap over 3 runs has 10 distinct resamples, and over runs that all scored the same
it is a zero-width interval. :func:`wilson_interval` (one rate), :func:`newcombe_difference` (two rates),
:func:`poi_score_interval` and :func:`poi_permutation_test` (P(A > B)) and :func:`paired_improvement` (seed-matched
runs) are score intervals and exact tests that hold there; :func:`excludes_null` is the decision rule that never
decides on a zero-width interval. :mod:`otta_lib.coverage` measures each interval's real coverage at n = 3 to 30
and declares the n from which it is trustworthy (the bootstrap of the IQM: 10 runs).

Rank agreement: :func:`kendall_tau_to_reference` gives Kendall's τ between our per-agent aggregates and a fixed
reference (the thesis's numbers), a bootstrap interval over our runs, which tests/test_rank_agreement.py finds
trustworthy at no n it tried (:data:`KENDALL_TAU_MIN_RUNS`), and a permutation test of τ = 0 that holds at any n.

Conditioning on convergence: the thesis reports Tr-AUC over "runs that converged on the first task" and
adaptive efficiency over runs that converged on both tasks. :func:`probability_of_improvement_over` applies
that filter by default (:data:`THESIS_CONDITIONING`) and says which in its ``conditioned_on`` column; without it
P(X > PPO) on Tr-AUC mostly measures how often each method learned the source task, not how it adapts.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from typing import Callable, Mapping, Sequence

import numpy as np
import pandas as pd
from rliable import library as rly
from rliable import metrics as rly_metrics

__all__ = [
    "METRICS",
    "MIN_RUNS",
    "THESIS_CONDITIONING",
    "HIGHER_IS_BETTER",
    "aggregate",
    "iqm",
    "probability_of_improvement",
    "probability_of_improvement_over",
    "performance_profile",
    "iqm_curve",
    "converged_runs",
    "censor_unadapted",
    "conditioning_label",
    "score_matrix",
    "rate",
    "rate_difference",
    "efficiency_over_runs",
    "range_difference",
    "shortcut_discovery_rate",
    "adaptive_frequency",
    "format_ci",
    "wilson_interval",
    "newcombe_difference",
    "poi_score_interval",
    "poi_permutation_test",
    "paired_improvement",
    "excludes_null",
    "MIN_AGENTS",
    "KENDALL_TAU_MIN_RUNS",
    "kendall_tau_to_reference",
]

#: The fewest runs an interval is computed over (below it: ``nan`` bounds, "no CI").
MIN_RUNS = 3

#: The thesis's convergence filter per metric (chapter 4): Tr-AUC and convergence efficiency over runs that
#: converged on the first task, adaptive/update efficiency over runs that converged on both tasks.
THESIS_CONDITIONING: dict[str, tuple[str, ...]] = {
    "transfer_auc": ("source",),
    "convergence_efficiency": ("source",),
    "adaptive_efficiency": ("source", "target"),
    "update_efficiency": ("source", "target"),
}

#: Direction of the per-run metrics of :func:`otta_lib.metrics.run_summary` (efficiencies and resilience:
#: lower is better).
HIGHER_IS_BETTER: dict[str, bool] = {
    "transfer_auc": True, "asymptotic_performance": True, "one_shot_performance": True,
    "source_asymptote": True, "no_adaptation_performance": True,
    "adaptive_efficiency": False, "update_efficiency": False, "convergence_efficiency": False,
    "resilience": False, "steps_to_shortcut": False,
}

def iqm(scores: np.ndarray) -> float:
    """The interquartile mean over all runs and tasks: rliable's ``aggregate_iqm``, which is
    ``scipy.stats.trim_mean(scores, 0.25, axis=None)``, computed the same way (the same partition, slice and mean,
    so bit-identical; NaN propagates) but without scipy's per-call signature inspection (about 0.5 ms a call).
    One kernel serves this and the bootstrap, which takes the IQM of a block of resamples at once."""
    a = np.asarray(scores, dtype=float).ravel()
    if a.size == 0 or np.isnan(a).any():
        return np.float64(np.nan)
    return _iqm_of_each(a[None])[0]


def _iqm_of_each(resamples: np.ndarray) -> np.ndarray:
    """:func:`iqm` of each ``resamples[i]``: each row partitioned, sliced and averaged as a 1-D array would be."""
    a = resamples.reshape(resamples.shape[0], -1)
    low = int(0.25 * a.shape[1])
    part = np.partition(a, (low, a.shape[1] - low - 1), axis=1)
    return np.mean(part[:, low:a.shape[1] - low], axis=1)


def iqm_per_point(curves: np.ndarray) -> np.ndarray:
    """The IQM at each point of ``(..., points)`` curves, over all leading axes (runs, tasks): bit-identical to
    ``scipy.stats.trim_mean(curves.reshape(-1, points), 0.25, axis=0)`` without its per-call inspection, with the
    kernel an IQM curve's bootstrap applies to a block of resamples at once."""
    return _iqm_per_point_of_each(np.asarray(curves, dtype=float)[None])[0]


def _iqm_per_point_of_each(resamples: np.ndarray) -> np.ndarray:
    """:func:`iqm_per_point` of each ``resamples[i]``, ``(resamples, points)``."""
    a = resamples.reshape(resamples.shape[0], -1, resamples.shape[-1])
    low = int(0.25 * a.shape[1])
    part = np.partition(a, (low, a.shape[1] - low - 1), axis=1)
    return np.mean(part[:, low:a.shape[1] - low], axis=1)


def score_distribution(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """The fraction of all (run, task) ``scores`` above each of ``taus``: rliable's ``score_distributions``
    (bit-identical: a mean of booleans is an exact count over the same n) in one comparison rather than a
    ``np.vectorize`` loop over ``taus``, which a profile's bootstrap runs once per resample."""
    return (np.asarray(scores, dtype=float).reshape(-1, 1) > np.asarray(taus, dtype=float)).mean(axis=0)


def average_score_distribution(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """The fraction of tasks whose mean over runs is above each of ``taus``: rliable's
    ``average_score_distributions``, vectorised over ``taus`` like :func:`score_distribution`."""
    task_means = np.mean(np.asarray(scores, dtype=float), axis=0).reshape(-1, 1)
    return (task_means > np.asarray(taus, dtype=float)).mean(axis=0)


METRICS: dict[str, Callable[[np.ndarray], float]] = {
    "iqm": iqm,
    "mean": rly_metrics.aggregate_mean,
    "median": rly_metrics.aggregate_median,
}


#: :data:`METRICS`, each computed for a stack of resamples ``(resamples, runs, tasks)`` at once.
_METRICS_OF_EACH: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "iqm": _iqm_of_each,
    "mean": lambda r: np.mean(np.mean(r, axis=1), axis=1),
    "median": lambda r: np.median(np.mean(r, axis=1), axis=1),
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


def _check_min_runs(min_runs) -> int:
    if isinstance(min_runs, bool) or not isinstance(min_runs, (int, np.integer)) or min_runs < 1:
        raise ValueError(f"min_runs must be a positive integer, got {min_runs!r}")
    return int(min_runs)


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


def _poi_of_each(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """:func:`_poi` of each pair of resamples ``(x[i], y[i])`` (exact counts, then the same mean over tasks)."""
    gt = (x[:, :, None, :] > y[:, None, :, :]).mean(axis=(1, 2))
    eq = (x[:, :, None, :] == y[:, None, :, :]).mean(axis=(1, 2))
    return np.mean(gt + 0.5 * eq, axis=1)


#: Resamples drawn and evaluated together: bounds the memory of a block (P(X > Y) compares every pair of runs).
_BLOCK = 500


def _percentile_interval(arrays: Sequence[np.ndarray], statistic_of_each, reps: int, confidence: float) -> np.ndarray:
    """rliable's stratified-bootstrap percentile interval, ``(2, k)``, with every resample evaluated at once.

    Bit-identical to ``rly.get_interval_estimates`` (``method="percentile"``, no task bootstrap; one array:
    ``StratifiedBootstrap``, several: ``StratifiedIndependentBootstrap``) from the same numpy global state,
    which tests/test_stats.py checks against rliable for every statistic here. Per resample rliable draws each
    array's run indices in turn with ``np.random.choice(runs, array.shape)``, which is the legacy generator's
    ``randint(0, runs, shape)``; one ``randint`` with per-element bounds consumes the stream in the same order.
    arch then takes ``np.percentile`` of each statistic at 100·α and 100·(1-α), α = (1 - confidence) / 2.
    rliable calls the statistic once per resample from Python (about 0.3 ms each): that loop was most of every
    notebook's aggregation time here, and would be 25x more at the paper's 50,000 resamples.

    ``statistic_of_each`` takes the resampled arrays, each with a leading resample axis, and returns
    ``(resamples,)`` or ``(resamples, k)``.
    """
    sizes = [int(np.prod(a.shape)) for a in arrays]
    high = np.concatenate([np.full(size, a.shape[0]) for a, size in zip(arrays, sizes)])
    # the columns a run index selects from: each task (and point) keeps its own, as rliable's strata do
    strata = [np.ix_(*[np.arange(n) for n in a.shape[1:]]) for a in arrays]
    values = []
    for start in range(0, reps, _BLOCK):
        block = min(_BLOCK, reps - start)
        drawn = np.random.randint(0, np.broadcast_to(high, (block, high.size)))
        resampled, offset = [], 0
        for a, size, cols in zip(arrays, sizes, strata):
            runs = drawn[:, offset:offset + size].reshape(block, *a.shape)
            resampled.append(a[(runs, *cols)])
            offset += size
        values.append(np.asarray(statistic_of_each(*resampled), dtype=float).reshape(block, -1))
    values = np.concatenate(values)
    alpha = (1.0 - confidence) / 2
    return np.array([np.percentile(values[:, i], [100 * alpha, 100 * (1.0 - alpha)])
                     for i in range(values.shape[1])]).T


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
    min_runs: int = MIN_RUNS,
) -> pd.DataFrame:
    """Point estimates and stratified-bootstrap CIs of aggregate metrics, one row per (algorithm, metric).

    ``scores``: algorithm -> ``(runs, tasks)`` (or ``(runs,)``) array. ``metrics``: names from :data:`METRICS`
    (``iqm`` = 25% trimmed mean over all runs and tasks, ``mean``, ``median`` = median of per-task means).
    Returns a DataFrame with columns ``algorithm, metric, estimate, ci_low, ci_high, n_runs`` in input order.
    All metrics of one algorithm are computed on the same bootstrap resamples. An algorithm with fewer than
    ``min_runs`` runs (after ``nan_policy``) gets its estimate and ``nan`` bounds.
    """
    scores = _as_dict("scores", scores)
    _check_common(reps, seed, confidence)
    min_runs = _check_min_runs(min_runs)
    if isinstance(metrics, str):
        metrics = (metrics,)
    unknown = [m for m in metrics if m not in METRICS]
    if unknown or not metrics:
        raise ValueError(f"unknown metric(s) {unknown or list(metrics)}; choose from {list(METRICS)}")
    fns = [METRICS[m] for m in metrics]

    def func(x):
        return np.array([f(x) for f in fns])

    def func_of_each(resamples):
        return np.stack([_METRICS_OF_EACH[m](resamples) for m in metrics], axis=1)

    rows = []
    for algo, raw in scores.items():
        arr = _as_scores(algo, raw, nan_policy)
        point = func(arr)
        interval = np.full((2, len(metrics)), math.nan)
        if arr.shape[0] >= min_runs:
            with _seeded(seed):
                if method == "percentile" and not task_bootstrap:
                    interval = _percentile_interval([arr], func_of_each, int(reps), confidence)
                else:
                    interval = rly.get_interval_estimates(
                        {algo: arr}, func, method=method, task_bootstrap=task_bootstrap, reps=int(reps),
                        confidence_interval_size=confidence)[1][algo]
        for j, m in enumerate(metrics):
            rows.append(dict(algorithm=algo, metric=m, estimate=float(point[j]), ci_low=float(interval[0, j]),
                             ci_high=float(interval[1, j]), n_runs=int(arr.shape[0])))
    return pd.DataFrame(rows, columns=["algorithm", "metric", "estimate", "ci_low", "ci_high", "n_runs"])


def probability_of_improvement(
    x: np.ndarray,
    y: np.ndarray,
    *,
    reps: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
    nan_policy: str = "raise",
    min_runs: int = MIN_RUNS,
) -> dict:
    """P(X > Y): the probability that a random run of X scores above a random run of Y, averaged over tasks
    (Mann-Whitney U / (n_x n_y), ties counting 1/2), with a CI from resampling the runs of X and of Y
    independently within each task. ``x``: ``(runs_x, tasks)``, ``y``: ``(runs_y, tasks)``, same tasks.
    Returns ``{"estimate", "ci_low", "ci_high", "n_x", "n_y"}`` (floats, run counts as ints); the bounds are
    ``nan`` when either side has fewer than ``min_runs`` runs. Note: higher *scores* are taken as better; for
    metrics where lower is better (efficiencies) pass the arguments negated. The arrays carry no convergence
    information: to compare over "runs that converged on the first task", as the thesis does, use
    :func:`probability_of_improvement_over` on a per-run table.
    """
    _check_common(reps, seed, confidence)
    min_runs = _check_min_runs(min_runs)
    xa, ya = _as_scores("x", x, nan_policy), _as_scores("y", y, nan_policy)
    if xa.shape[1] != ya.shape[1]:
        raise ValueError(f"x and y must have the same number of tasks, got {xa.shape[1]} and {ya.shape[1]}")
    counts = dict(n_x=int(xa.shape[0]), n_y=int(ya.shape[0]))
    if min(xa.shape[0], ya.shape[0]) < min_runs:  # no bootstrap: its interval would not be shown
        return dict(estimate=_poi(xa, ya), ci_low=math.nan, ci_high=math.nan, **counts)

    with _seeded(seed):
        interval = _percentile_interval([xa, ya], _poi_of_each, int(reps), confidence)
    return dict(estimate=_poi(xa, ya), ci_low=float(interval[0, 0]), ci_high=float(interval[1, 0]), **counts)


def performance_profile(
    scores: Mapping[str, np.ndarray],
    taus: Sequence[float] | np.ndarray,
    *,
    reps: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
    use_score_distribution: bool = True,
    nan_policy: str = "raise",
    min_runs: int = MIN_RUNS,
) -> pd.DataFrame:
    """Performance profiles: for each threshold ``tau``, the fraction of (run, task) scores ``> tau``
    (``use_score_distribution=False``: the fraction of tasks whose mean over runs is ``> tau``), with CIs
    (``nan`` for an algorithm with fewer than ``min_runs`` runs).
    Returns a long DataFrame with columns ``algorithm, tau, estimate, ci_low, ci_high``."""
    scores = _as_dict("scores", scores)
    _check_common(reps, seed, confidence)
    min_runs = _check_min_runs(min_runs)
    tau_arr = np.asarray(taus, dtype=float).ravel()
    if tau_arr.size == 0 or not np.isfinite(tau_arr).all():
        raise ValueError(f"taus must be a non-empty sequence of finite numbers, got {taus!r}")
    profile = score_distribution if use_score_distribution else average_score_distribution

    def profile_of_each(resamples):  # rliable's create_performance_profile: the profile's interval per tau
        if use_score_distribution:
            return (resamples.reshape(resamples.shape[0], -1, 1) > tau_arr).mean(axis=1)
        return (np.mean(resamples, axis=1)[..., None] > tau_arr).mean(axis=1)

    frames = []
    for algo, raw in scores.items():
        arr = _as_scores(algo, raw, nan_policy)
        lo = hi = np.nan
        if arr.shape[0] >= min_runs:
            with _seeded(seed):
                lo, hi = _percentile_interval([arr], profile_of_each, int(reps), confidence)
        frames.append(pd.DataFrame(dict(algorithm=algo, tau=tau_arr, estimate=profile(arr, tau_arr),
                                        ci_low=lo, ci_high=hi)))
    return pd.concat(frames, ignore_index=True)


def iqm_curve(
    curves: Mapping[str, np.ndarray],
    *,
    steps: Sequence[float] | np.ndarray | None = None,
    reps: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
    nan_policy: str = "raise",
    min_runs: int = MIN_RUNS,
) -> pd.DataFrame:
    """IQM learning curves with pointwise CIs: at each point, the IQM over all runs (and tasks), with a
    stratified-bootstrap CI resampling runs (``nan`` bounds for an algorithm with fewer than ``min_runs``
    runs: draw no band). ``curves``: algorithm -> ``(runs, points)`` or
    ``(runs, tasks, points)`` array, all sharing the same points (``steps``, default ``0..points-1``: put the
    curves on a common grid first, e.g. env steps since injection). Returns columns
    ``algorithm, step, estimate, ci_low, ci_high``."""
    curves = _as_dict("curves", curves)
    _check_common(reps, seed, confidence)
    min_runs = _check_min_runs(min_runs)
    frames = []
    for algo, raw in curves.items():
        arr = _as_scores(algo, raw, nan_policy, ndim=(2, 3))
        if arr.ndim == 2:  # (runs, points) -> (runs, 1 task, points)
            arr = arr[:, None, :]
        n_points = arr.shape[2]
        x = np.arange(n_points, dtype=float) if steps is None else np.asarray(steps, dtype=float).ravel()
        if x.size != n_points:
            raise ValueError(f"steps has {x.size} values but the curves of {algo!r} have {n_points} points")

        lo = hi = np.nan
        if arr.shape[0] >= min_runs:
            with _seeded(seed):
                lo, hi = _percentile_interval([arr], _iqm_per_point_of_each, int(reps), confidence)
        frames.append(pd.DataFrame(dict(algorithm=algo, step=x, estimate=iqm_per_point(arr), ci_low=lo,
                                        ci_high=hi)))
    return pd.concat(frames, ignore_index=True)


_CONVERGED_COLUMNS = {"source": "converged_source", "target": "converged_target"}


def converged_runs(per_run: pd.DataFrame, on: str | Sequence[str] = "source") -> pd.DataFrame:
    """The thesis's convergence filter: the rows of a per-run table (e.g. ``metrics.run_summary`` rows) of
    "runs that converged on the first task" (``on="source"``, the thesis's filter for Tr-AUC), or of runs that
    converged on both tasks (``on=("source", "target")``, its filter for adaptive efficiency); see
    :data:`THESIS_CONDITIONING` and :func:`conditioning_label` for the words a table states it with. Reads the
    boolean columns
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


def censor_unadapted(per_run: pd.DataFrame, value: str, task: str = "novelty") -> pd.DataFrame:
    """A copy of a per-run table in which every run that converged on the first task but never on the second
    gets, on the efficiency ``value``, a score worse than every run of its task that re-converged.

    The thesis compares adaptive (and update) efficiency over runs that converged on both tasks, which drops
    exactly the runs that failed to adapt: an agent that never re-converges within the budget leaves nothing to
    compare and its claim looks untestable although the data answer it. Censored at the budget instead (the
    runs that never re-converged took longer than the budget, so longer than any that did), the comparison runs
    over the runs that converged on the first task, and a probability of improvement counts such a run as
    slower than every run that re-converged and tied with every other one that did not. Only the ranks matter
    there, so the censored score is the task's largest finite ``value`` plus 1 (1 where none is finite). Use it
    with ``on="source"``; ``value`` must be a lower-is-better metric of :data:`HIGHER_IS_BETTER`. A run whose
    ``value`` is ``nan`` for another reason (it re-converged but the metric is undefined, as on a shortcut
    novelty) is left as it is.
    """
    if value not in HIGHER_IS_BETTER or HIGHER_IS_BETTER[value]:
        allowed = sorted(k for k, up in HIGHER_IS_BETTER.items() if not up)
        raise ValueError(f"censor_unadapted censors a lower-is-better efficiency; got {value!r}, allowed: {allowed}")
    for col in (value, task, *_CONVERGED_COLUMNS.values()):
        if col not in per_run.columns:
            raise ValueError(f"per-run table has no column {col!r}")
    converged_runs(per_run, on=("source", "target"))  # both convergence columns must be boolean
    failed = (per_run["converged_source"].astype(bool) & ~per_run["converged_target"].astype(bool)).to_numpy()
    out = per_run.copy()
    out[value] = out[value].astype(float)
    worst = (out.groupby(task, sort=False)[value].transform("max") + 1.0).fillna(1.0)
    out.loc[failed, value] = worst[failed]
    return out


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


# --------------------------------------------------------------------------------------------------------------
# conditioning, comparisons over per-run tables, rates, formatting


_CONDITION_WORDS = {
    (): "all runs",
    ("source",): "runs that converged on the first task",
    ("target",): "runs that converged on the second task",
    ("source", "target"): "runs that converged on both tasks",
}


def _resolve_on(on, value: str | None = None) -> tuple[str, ...]:
    """``on`` as a sorted tuple of 'source'/'target' (``()``: no filter); ``"thesis"`` looks ``value`` up."""
    if on == "thesis":
        if value not in THESIS_CONDITIONING:
            raise ValueError(f"the thesis states no convergence filter for {value!r} (it does for "
                             f"{sorted(THESIS_CONDITIONING)}): pass on='source', ('source', 'target') or None")
        return THESIS_CONDITIONING[value]
    if on is None:
        return ()
    on_t = (on,) if isinstance(on, str) else tuple(on)
    bad = [o for o in on_t if o not in _CONVERGED_COLUMNS]
    if bad or not on_t:
        raise ValueError(f"on must be 'thesis', None, or name 'source' and/or 'target', got {on!r}")
    return tuple(o for o in ("source", "target") if o in on_t)


def conditioning_label(on="source", value: str | None = None) -> str:
    """The words a table states its convergence filter with: ``"runs that converged on the first task"``
    (``on="source"``), ``"... on both tasks"`` (``("source", "target")``), ``"all runs"`` (``None``);
    ``on="thesis"`` names the thesis's filter for metric ``value`` (:data:`THESIS_CONDITIONING`)."""
    return _CONDITION_WORDS[_resolve_on(on, value)]


def _filter(per_run: pd.DataFrame, on: tuple[str, ...]) -> pd.DataFrame:
    return converged_runs(per_run, on=on) if on else per_run.copy()


def _need_columns(per_run, *cols) -> None:
    if not isinstance(per_run, pd.DataFrame):
        raise TypeError(f"per_run must be a pandas.DataFrame, got {type(per_run).__name__}")
    missing = [c for c in cols if c not in per_run.columns]
    if missing:
        raise ValueError(f"per-run table has no column(s) {missing}")


def probability_of_improvement_over(
    per_run: pd.DataFrame,
    value: str = "transfer_auc",
    baseline: str = "ppo",
    *,
    on="thesis",
    algorithm: str = "agent",
    task: str = "novelty",
    higher_is_better: bool | None = None,
    reps: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
    min_runs: int = MIN_RUNS,
    interval: str = "bootstrap",
) -> pd.DataFrame:
    """P(X > baseline) on ``value`` for every other algorithm X of a per-run table, task by task, over the runs
    the thesis compares.

    ``on`` is the convergence filter applied to both sides before comparing (:func:`converged_runs`):
    ``"thesis"`` (default) takes the thesis's filter for ``value`` from :data:`THESIS_CONDITIONING` -- for
    Tr-AUC "runs that converged on the first task", for adaptive efficiency runs that converged on both -- and
    is a ``ValueError`` for a metric it states none for; ``"source"``, ``("source", "target")`` or ``None`` (all
    runs) choose explicitly. Runs whose ``value`` is ``nan`` (undefined there) are then left out.

    For each task (the sorted values of column ``task``) and algorithm (column ``algorithm``, in order of first
    appearance, ``baseline`` excluded) it is :func:`probability_of_improvement` of the remaining X runs against
    the remaining baseline runs on that task, with the scores negated where lower is better
    (``higher_is_better``; ``None`` reads :data:`HIGHER_IS_BETTER` and is a ``ValueError`` for an unknown
    metric), so ``estimate > 0.5`` always means X is better. One task at a time, because after conditioning
    the runs left differ between tasks.

    ``interval``: ``"bootstrap"`` (default: rliable's stratified percentile bootstrap, trustworthy from 20 runs
    per side by :mod:`otta_lib.coverage`) or ``"score"`` (:func:`poi_score_interval`, Newcombe's score interval,
    trustworthy from 5: the one a verdict at this project's n reads; computed at any n, the verdict rule decides
    whether it may be used). Returns columns ``<task>, algorithm, metric, estimate, ci_low, ci_high, n_x, n_y``
    (runs compared), ``runs_x, runs_y`` (runs before conditioning), ``conditioned_on``
    (:func:`conditioning_label`) and ``interval`` (the name :data:`otta_lib.coverage.INTERVALS` gives it:
    ``"poi_bootstrap"`` or ``"poi_score"``, which :meth:`otta_lib.verdicts.Claim.check` reads); the estimate is
    ``nan`` where a side has no run left, the bootstrap's bounds ``nan`` where a side has fewer than
    ``min_runs``.
    """
    if interval not in _POI_INTERVALS:
        raise ValueError(f"interval must be one of {list(_POI_INTERVALS)}, got {interval!r}")
    _need_columns(per_run, value, algorithm, task)
    on_t = _resolve_on(on, value)
    if higher_is_better is None:
        if value not in HIGHER_IS_BETTER:
            raise ValueError(f"direction of {value!r} unknown: pass higher_is_better=True or False")
        higher_is_better = HIGHER_IS_BETTER[value]
    if not isinstance(higher_is_better, (bool, np.bool_)):
        raise ValueError(f"higher_is_better must be True, False or None, got {higher_is_better!r}")
    algos = list(dict.fromkeys(per_run[algorithm]))
    if baseline not in algos:
        raise ValueError(f"baseline {baseline!r} is not in column {algorithm!r}; algorithms present: {algos}")
    kept = _filter(per_run, on_t)
    sign = 1.0 if higher_is_better else -1.0
    rows = []
    for t in sorted(per_run[task].unique()):
        def scores(a, table):
            v = table[(table[task] == t) & (table[algorithm] == a)][value].to_numpy(dtype=float)
            return sign * v[~np.isnan(v)]

        def total(a):
            return int(((per_run[task] == t) & (per_run[algorithm] == a)).sum())

        y = scores(baseline, kept)
        for a in algos:
            if a == baseline:
                continue
            x = scores(a, kept)
            if not (len(x) and len(y)):
                p = dict(estimate=math.nan, ci_low=math.nan, ci_high=math.nan, n_x=len(x), n_y=len(y))
            elif interval == "score":
                p = poi_score_interval(x, y, confidence=confidence)
            else:
                p = probability_of_improvement(x[:, None], y[:, None], reps=reps, seed=seed,
                                               confidence=confidence, min_runs=min_runs)
            rows.append({task: t, "algorithm": a, "metric": value, **p, "runs_x": total(a),
                         "runs_y": total(baseline), "conditioned_on": _CONDITION_WORDS[on_t],
                         "interval": _POI_INTERVALS[interval]})
    return pd.DataFrame(rows, columns=[task, "algorithm", "metric", "estimate", "ci_low", "ci_high", "n_x", "n_y",
                                       "runs_x", "runs_y", "conditioned_on", "interval"])


#: probability_of_improvement_over's intervals, by the names otta_lib.coverage.INTERVALS gives them.
_POI_INTERVALS = {"bootstrap": "poi_bootstrap", "score": "poi_score"}


def _outcomes(outcomes) -> list[bool]:
    """One boolean per run, ``None``/``nan`` (outcome undefined for that run) left out; anything else is a
    ValueError naming it."""
    kept = []
    for v in list(outcomes):
        if v is None or (isinstance(v, (float, np.floating)) and math.isnan(v)):
            continue
        if not isinstance(v, (bool, np.bool_)) and v not in (0, 1):
            raise ValueError(f"outcomes must be booleans (or None for undefined), got {v!r}")
        kept.append(bool(v))
    return kept


def rate(outcomes, *, confidence: float = 0.95, min_runs: int = MIN_RUNS) -> dict:
    """The fraction of runs with a positive outcome, with a Wilson score interval.

    ``outcomes``: one boolean per run; ``None``/``nan`` entries (outcome undefined for that run) are left out
    and not counted. Returns ``{"estimate", "ci_low", "ci_high", "n_runs", "successes"}``; ``nan`` estimate
    with no run, ``nan`` bounds with fewer than ``min_runs``. Wilson rather than the bootstrap used elsewhere:
    the percentile bootstrap of outcomes that are all equal (5 of 5 runs found the shortcut) is the zero-width
    interval [1, 1], which would read as certainty; Wilson's is [0.57, 1].
    """
    from scipy.stats import norm

    if isinstance(confidence, bool) or not isinstance(confidence, (int, float)) or not (0 < confidence < 1):
        raise ValueError(f"confidence must be a number in (0, 1), got {confidence!r}")
    min_runs = _check_min_runs(min_runs)
    kept = _outcomes(outcomes)
    n, k = len(kept), int(sum(kept))
    out = dict(estimate=math.nan, ci_low=math.nan, ci_high=math.nan, n_runs=n, successes=k)
    if n == 0:
        return out
    p = k / n
    out["estimate"] = p
    if n >= min_runs:
        z = float(norm.ppf(0.5 + confidence / 2))
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        # exactly 0 with no success and 1 with no failure (the formula leaves rounding residue there)
        out["ci_low"] = 0.0 if k == 0 else max(0.0, centre - half)
        out["ci_high"] = 1.0 if k == n else min(1.0, centre + half)
    return out


def rate_difference(outcomes_x, outcomes_y, *, confidence: float = 0.95) -> dict:
    """The difference of two rates, ``p_x - p_y``, from one boolean outcome per run on each side, with
    Newcombe's hybrid score interval (:func:`newcombe_difference`).

    ``None``/``nan`` outcomes are left out, as :func:`rate` leaves them out. Two rates are compared this way
    rather than by P(X > Y) over 0/1 outcomes with the bootstrap: when every run of both sides scored the same
    (0 of 29 against 0 of 10), that bootstrap is the zero-width ``[0.5, 0.5]`` and reads as certainty, while
    Newcombe's interval is about ``[-0.28, 0.12]``: the data cannot tell. Returns ``{"estimate", "ci_low",
    "ci_high", "n_x", "n_y", "successes_x", "successes_y", "interval"}`` (``interval``: ``"newcombe"``, the name
    :data:`otta_lib.coverage.INTERVALS` gives it); ``nan`` estimate and bounds where a side has no run.
    """
    x, y = _outcomes(outcomes_x), _outcomes(outcomes_y)
    if not (x and y):
        return dict(estimate=math.nan, ci_low=math.nan, ci_high=math.nan, n_x=len(x), n_y=len(y),
                    successes_x=int(sum(x)), successes_y=int(sum(y)), interval="newcombe")
    return {**newcombe_difference(int(sum(x)), len(x), int(sum(y)), len(y), confidence), "interval": "newcombe"}


def _groups(per_run: pd.DataFrame, by) -> list:
    by = [by] if isinstance(by, str) else list(by)
    _need_columns(per_run, *by)
    return by, [(k if isinstance(k, tuple) else (k,)) for k in per_run.groupby(by, sort=True).groups]


def _in_group(table: pd.DataFrame, by, key) -> pd.DataFrame:
    mask = np.ones(len(table), dtype=bool)
    for col, k in zip(by, key):
        mask &= (table[col] == k).to_numpy()
    return table[mask]


def shortcut_discovery_rate(
    per_run: pd.DataFrame,
    *,
    on="source",
    by=("novelty", "agent"),
    confidence: float = 0.95,
    min_runs: int = MIN_RUNS,
    reps: int = 2000,
    seed: int = 0,
) -> pd.DataFrame:
    """Shortcut discovery per group: the fraction of runs whose target asymptote beats the old path's return,
    and how many env steps the discovering runs took to it.

    Reads :func:`otta_lib.metrics.run_summary`'s ``shortcut_discovered`` (see
    :func:`otta_lib.metrics.shortcut_discovery`) and ``steps_to_shortcut`` columns. By default over "runs that
    converged on the first task" (``on="source"``): a run that never learned the old path "discovers" any
    solution, so without the filter this counts source failures. Runs whose outcome is undefined (``None``) are
    not counted. Returns one row per group of ``by`` with ``runs`` (before conditioning), ``n_runs`` (counted),
    ``discovered``, the :func:`rate` ``estimate, ci_low, ci_high`` (Wilson), ``steps_iqm, steps_ci_low,
    steps_ci_high`` (:func:`aggregate` IQM of ``steps_to_shortcut`` over the discovering runs, ``nan`` bounds
    under ``min_runs`` of them) and ``conditioned_on``.
    """
    _need_columns(per_run, "shortcut_discovered", "steps_to_shortcut")
    on_t = _resolve_on(on)
    by, keys = _groups(per_run, by)
    kept = _filter(per_run, on_t)
    rows = []
    for key in keys:
        g = _in_group(kept, by, key)
        r = rate(g["shortcut_discovered"].tolist(), confidence=confidence, min_runs=min_runs)
        # a boolean array, not a Series: an empty group's empty object Series would select columns, not rows
        found = g[g["shortcut_discovered"].map(lambda v: v is True or v is np.True_).to_numpy(dtype=bool)]
        steps = found["steps_to_shortcut"].to_numpy(dtype=float)
        steps = steps[~np.isnan(steps)]
        if len(steps):
            a = aggregate({"steps": steps}, ("iqm",), reps=reps, seed=seed, confidence=confidence,
                          min_runs=min_runs).iloc[0]
            st = (a["estimate"], a["ci_low"], a["ci_high"])
        else:
            st = (math.nan, math.nan, math.nan)
        rows.append({**dict(zip(by, key)), "runs": len(_in_group(per_run, by, key)), "n_runs": r["n_runs"],
                     "discovered": r["successes"], "estimate": r["estimate"], "ci_low": r["ci_low"],
                     "ci_high": r["ci_high"], "steps_iqm": st[0], "steps_ci_low": st[1], "steps_ci_high": st[2],
                     "conditioned_on": _CONDITION_WORDS[on_t]})
    return pd.DataFrame(rows, columns=by + ["runs", "n_runs", "discovered", "estimate", "ci_low", "ci_high",
                                            "steps_iqm", "steps_ci_low", "steps_ci_high", "conditioned_on"])


def adaptive_frequency(
    per_run: pd.DataFrame,
    *,
    old_solution: str = "undefined",
    by=("novelty", "agent"),
    confidence: float = 0.95,
    min_runs: int = MIN_RUNS,
) -> pd.DataFrame:
    """Adaptive frequency per group of a per-run table: among "runs that converged on the first task", the
    fraction that converged on the second (the appendix's table), with a Wilson interval (:func:`rate`).

    With ``old_solution="undefined"`` (default) a source-converged run whose old solution already passes the
    target-convergence bar (``old_solution_converged`` true, from :func:`otta_lib.metrics.run_summary`) is not
    counted: it converged on the target without adapting, as every run does on a shortcut novelty whose old
    path still works, which would make the frequency 1.0 for every method. ``"measure"`` counts it. Needs
    boolean ``converged_source`` / ``converged_target`` on the counted runs. Returns one row per group of
    ``by`` with ``runs``, ``converged_source``, ``old_solution`` (runs left out), ``n_runs`` (counted),
    ``successes`` (counted runs that converged on the second task), ``estimate, ci_low, ci_high`` (Wilson, the
    interval :data:`otta_lib.coverage.INTERVALS` calls ``"wilson"``) and ``conditioned_on``; ``nan`` estimate
    where no run is left.
    """
    if old_solution not in ("undefined", "measure"):
        raise ValueError(f"old_solution must be 'undefined' or 'measure', got {old_solution!r}")
    _need_columns(per_run, "converged_source", "converged_target",
                  *(("old_solution_converged",) if old_solution == "undefined" else ()))
    by, keys = _groups(per_run, by)
    source = converged_runs(per_run, on="source")
    rows = []
    for key in keys:
        g = _in_group(source, by, key)
        left_out = (g["old_solution_converged"].map(lambda v: v is True or v is np.True_)
                    if old_solution == "undefined" else pd.Series(False, index=g.index))
        counted = converged_runs(g[~left_out.to_numpy(dtype=bool)], on="target") if len(g) else g
        outcomes = [True] * len(counted) + [False] * (int((~left_out).sum()) - len(counted))
        r = rate(outcomes, confidence=confidence, min_runs=min_runs)
        rows.append({**dict(zip(by, key)), "runs": len(_in_group(per_run, by, key)), "converged_source": len(g),
                     "old_solution": int(left_out.sum()), "n_runs": r["n_runs"], "successes": r["successes"],
                     "estimate": r["estimate"], "ci_low": r["ci_low"], "ci_high": r["ci_high"],
                     "conditioned_on": _CONDITION_WORDS[("source",)]})
    return pd.DataFrame(rows, columns=by + ["runs", "converged_source", "old_solution", "n_runs", "successes",
                                            "estimate", "ci_low", "ci_high", "conditioned_on"])


def efficiency_over_runs(per_run: pd.DataFrame, value: str, *, reps: int = 2000, seed: int = 0,
                         confidence: float = 0.95, min_runs: int = MIN_RUNS) -> dict:
    """The IQM of a post-novelty efficiency over the runs the thesis averages it over, and what became of the
    others: one cell of a table such as Table 6.1 or 4.2.

    Of the rows of ``per_run`` (one agent on one task) that converged on the first task -- ``runs`` of them --
    those that never converged on the second are ``failed`` (they failed to adapt within the budget; the thesis
    averages efficiencies over "runs that converged on both tasks", which drops them); of the rest, those whose
    ``value`` is ``nan`` because the old solution already met the level are ``old_path``
    (``old_solution_meets_threshold`` true: nothing was adapted), those ``nan`` for another reason (or whose
    target convergence is unknown, ``None``) are ``undefined``, and the others, ``n_runs`` of them, are
    aggregated (:func:`aggregate`, IQM with its percentile-bootstrap CI; ``nan`` bounds under ``min_runs``).

    A cell that printed only that IQM and its ``n_runs`` would show n = 4 beside a column with n = 5, and
    "undefined" where no run adapted at all; :func:`format_ci` of the returned row prints both counts and why
    (``"20.6 [6.56, 30.6] (n=4 of 5: 1 failed to adapt)"``, ``"failed to adapt (0 of 5)"``). ``value`` must be
    a lower-is-better efficiency of :data:`HIGHER_IS_BETTER`. Returns ``{"estimate", "ci_low", "ci_high",
    "n_runs", "runs", "failed", "old_path", "undefined", "conditioned_on"}``.
    """
    if value not in HIGHER_IS_BETTER or HIGHER_IS_BETTER[value]:
        allowed = sorted(k for k, up in HIGHER_IS_BETTER.items() if not up)
        raise ValueError(f"efficiency_over_runs takes a lower-is-better efficiency; got {value!r}, allowed: {allowed}")
    _need_columns(per_run, value, "converged_source", "converged_target")
    src = converged_runs(per_run, on="source")

    def is_true(v):
        return v is True or v is np.True_

    target = src["converged_target"].map(lambda v: None if v is None or (isinstance(v, float) and math.isnan(v))
                                         else bool(v))
    failed = target.map(lambda v: v is False).to_numpy(dtype=bool)
    adapted = target.map(lambda v: v is True).to_numpy(dtype=bool)
    values = src[value].to_numpy(dtype=float)
    old = (src["old_solution_meets_threshold"].map(is_true).to_numpy(dtype=bool)
           if "old_solution_meets_threshold" in src.columns else np.zeros(len(src), dtype=bool))
    kept = adapted & ~np.isnan(values)
    old_path = adapted & np.isnan(values) & old
    out = dict(estimate=math.nan, ci_low=math.nan, ci_high=math.nan, n_runs=int(kept.sum()), runs=len(src),
               failed=int(failed.sum()), old_path=int(old_path.sum()),
               undefined=int(len(src) - kept.sum() - failed.sum() - old_path.sum()),
               conditioned_on=_CONDITION_WORDS[("source", "target")])
    if kept.any():
        a = aggregate({value: values[kept]}, ("iqm",), reps=reps, seed=seed, confidence=confidence,
                      min_runs=min_runs).iloc[0]
        out.update(estimate=float(a["estimate"]), ci_low=float(a["ci_low"]), ci_high=float(a["ci_high"]))
    return out


def range_difference(first: Mapping[str, Mapping[str, Sequence[float]]],
                     second: Mapping[str, Mapping[str, Sequence[float]]], *, reps: int = 2000, seed: int = 0,
                     confidence: float = 0.95) -> dict:
    """How much more the methods differ on one set of tasks than on another: the mean over the tasks of
    ``first`` of the range (largest minus smallest) of the methods' IQMs, minus the same over the tasks of
    ``second``, with a percentile-bootstrap CI that resamples each (task, method)'s runs on their own.

    ``first``, ``second``: task -> method -> that method's per-run scores on the task (1-D, no NaN). Every task
    of both must hold the **same methods**: a range over 8 methods is not comparable with one over 11 (more
    methods, a wider range), so a different set is a ``ValueError`` naming it. The bootstrap draws from
    ``numpy.random.default_rng(seed)`` (the global generator is left alone). Each range rests on IQM
    bootstraps, so a verdict reads it as ``"iqm_bootstrap"`` (trustworthy from 10 runs per cell by
    :mod:`otta_lib.coverage`), over the fewest runs of any cell. Returns ``{"estimate", "ci_low", "ci_high",
    "n_runs"`` (the fewest runs of any cell), ``"methods"`` (their names, sorted), ``"interval"``
    (``"iqm_bootstrap"``)``}``.
    """
    _check_common(reps, seed, confidence)
    cells = {**{("first", t): m for t, m in first.items()}, **{("second", t): m for t, m in second.items()}}
    if not first or not second:
        raise ValueError("range_difference needs at least one task on each side")
    methods = {key: sorted(m) for key, m in cells.items()}
    reference = next(iter(methods.values()))
    if len(reference) < 2:
        raise ValueError(f"a range needs at least two methods per task, got {reference}")
    for (side, task), names in methods.items():
        if names != reference:
            raise ValueError(f"every task must hold the same methods: {task!r} ({side}) has {names}, "
                             f"another task {reference}")
    rng = np.random.default_rng(seed)
    point, boot, fewest = {}, {}, None
    for key, by_method in cells.items():
        iqms, draws = [], []
        for name in reference:
            v = _one_task(f"scores of {name!r} on {key[1]!r}", by_method[name])
            fewest = len(v) if fewest is None else min(fewest, len(v))
            iqms.append(float(iqm(v)))
            draws.append(_iqm_of_each(v[rng.integers(len(v), size=(int(reps), len(v)))]))
        point[key] = max(iqms) - min(iqms)
        boot[key] = np.ptp(np.stack(draws), axis=0)

    def difference(values):
        return (np.mean([values[k] for k in values if k[0] == "first"], axis=0)
                - np.mean([values[k] for k in values if k[0] == "second"], axis=0))

    alpha = (1.0 - confidence) / 2
    low, high = np.percentile(difference(boot), [100 * alpha, 100 * (1 - alpha)])
    return dict(estimate=float(difference(point)), ci_low=float(low), ci_high=float(high), n_runs=int(fewest),
                methods=list(reference), interval="iqm_bootstrap")


#: The runs a cell leaves out, as format_ci words them (the counts of efficiency_over_runs).
_LEFT_OUT = (("failed", "failed to adapt"), ("old_path", "old path already met the level"),
             ("undefined", "undefined"))


def _count(row, key) -> int:
    """A count column of a row, 0 where it is missing or NaN (a table that mixes rows with and without it)."""
    v = row.get(key) if hasattr(row, "get") else None
    if v is None or (isinstance(v, (float, np.floating)) and math.isnan(v)):
        return 0
    return int(v)


def format_ci(estimate, ci_low=None, ci_high=None, n=None, *, digits: int = 3, min_runs: int = MIN_RUNS) -> str:
    """One table cell: ``"0.912 [0.88, 0.94] (n=5)"``; ``"0.912 (n=2, no CI)"`` under ``min_runs`` runs or
    without bounds; ``"undefined (n=5)"`` for a ``nan`` estimate over runs; ``"— (n=0)"`` with no run.

    A row of :func:`efficiency_over_runs` (with ``runs``, ``failed``, ``old_path``, ``undefined``) says which runs
    it left out and why, so that a failure never reads as a blank and two columns never show different n
    unexplained: ``"20.6 [6.56, 30.6] (n=4 of 5: 1 failed to adapt)"``; ``"failed to adapt (0 of 5)"`` where no
    run adapted; ``"undefined: old path already met the level (n=4)"`` where every run's old solution did.

    ``estimate`` may instead be a row (mapping / Series) of :func:`aggregate` (``estimate, ci_low, ci_high,
    n_runs``) or :func:`probability_of_improvement` / :func:`probability_of_improvement_over` (``n_x, n_y``:
    printed ``n=4 vs 5``, the smaller deciding whether a CI is shown). ``n`` is required: an interval is
    never printed without the count it rests on.
    """
    row = None
    if isinstance(estimate, (Mapping, pd.Series)):
        row = estimate
        estimate, ci_low, ci_high = row["estimate"], row.get("ci_low"), row.get("ci_high")
        if "n_x" in row and "n_y" in row:
            n = (row["n_x"], row["n_y"])
        else:
            n = row.get("n_runs", row.get("n"))
    if n is None:
        raise ValueError("format_ci needs n, the number of runs behind the estimate")
    counts = tuple(int(v) for v in n) if isinstance(n, (tuple, list)) else (int(n),)
    n_text = "n=" + " vs ".join(str(c) for c in counts)
    _check_min_runs(min_runs)

    def num(v):
        return f"{float(v):.{digits}g}"

    # the runs a row of efficiency_over_runs left out, and why (other rows' "runs", e.g. shortcut_discovery_rate's
    # runs before conditioning, are not counts of runs left out of this estimate)
    counted = row is not None and any(key in row for key, _ in _LEFT_OUT)
    runs = _count(row, "runs") if counted else 0
    left_out = {key: _count(row, key) for key, _ in _LEFT_OUT} if counted else {}
    why = ", ".join(f"{left_out[key]} {word}" for key, word in _LEFT_OUT if left_out.get(key))
    if len(counts) == 1 and runs > counts[0] and why:
        n_text = f"n={counts[0]} of {runs}: {why}"
    est = math.nan if estimate is None else float(estimate)
    if math.isnan(est):
        if len(counts) == 1 and counts[0] == 0 and runs:
            if left_out.get("failed") == runs:
                return f"failed to adapt (0 of {runs})"
            if left_out.get("old_path") == runs:
                return f"undefined: old path already met the level (n={runs})"
            return f"undefined ({n_text})"
        return f"— ({n_text})" if min(counts) == 0 else f"undefined ({n_text})"
    bounds = [math.nan if v is None else float(v) for v in (ci_low, ci_high)]
    if min(counts) < min_runs or any(math.isnan(b) for b in bounds):
        return f"{num(est)} ({n_text}, no CI)"
    return f"{num(est)} [{num(bounds[0])}, {num(bounds[1])}] ({n_text})"


# --------------------------------------------------------------------------------------------------------------
# intervals that hold at small n (issue 34, section 2)
#
# A percentile bootstrap over 3 runs has 10 distinct resamples; over runs that all scored the same it is the
# zero-width interval of that score. The intervals below are score intervals (Wilson's, Newcombe's) and exact
# permutation tests, whose coverage at the project's n otta_lib.coverage measures and tests/test_coverage.py pins.
# Each takes plain counts or plain 1-D arrays of one task's per-run scores and returns a plain dict, as rate and
# probability_of_improvement do; verdicts.Claim.check reads those rows.


def _z(confidence) -> float:
    from scipy.stats import norm

    if isinstance(confidence, bool) or not isinstance(confidence, (int, float)) or not (0 < confidence < 1):
        raise ValueError(f"confidence must be a number in (0, 1), got {confidence!r}")
    return float(norm.ppf(0.5 + confidence / 2))


def _count_array(name: str, value) -> np.ndarray:
    """``value`` as an int64 array of whole numbers (a count or an array of them), or a ValueError naming it."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a whole number or an array of them, got {value!r}") from None
    if arr.size == 0:
        raise ValueError(f"{name} is empty: give at least one count")
    if isinstance(value, (bool, np.bool_)) or not np.isfinite(arr).all() or (arr != np.round(arr)).any():
        raise ValueError(f"{name} must be whole numbers, got {value!r}")
    return arr.astype(np.int64)


def _binomial_counts(k_name: str, k, n_name: str, n) -> tuple[np.ndarray, np.ndarray]:
    ka, na = _count_array(k_name, k), _count_array(n_name, n)
    if (na < 1).any():
        raise ValueError(f"{n_name} (runs) must be at least 1, got {n!r}")
    try:
        ka, na = np.broadcast_arrays(ka, na)
    except ValueError:
        raise ValueError(f"{k_name} and {n_name} have shapes {ka.shape} and {na.shape} that do not match") from None
    if ((ka < 0) | (ka > na)).any():
        raise ValueError(f"{k_name} must be success counts between 0 and {n_name} = {n!r}, got {k!r}")
    return ka, na


def _plain(value, scalar: bool):
    """A Python float from a 0-d result when the inputs were scalars (as :func:`rate` returns), else the array."""
    return float(value) if scalar else value


def _wilson(k: np.ndarray, n: np.ndarray, z: float) -> tuple[np.ndarray, np.ndarray]:
    # the arithmetic of rate(), operation for operation, so the two agree to the last bit
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    low = np.where(k == 0, 0.0, np.maximum(0.0, centre - half))
    high = np.where(k == n, 1.0, np.minimum(1.0, centre + half))
    return low, high


def wilson_interval(successes, n, confidence: float = 0.95):
    """Wilson's score interval for a binomial proportion, ``(low, high)``: the bounds :func:`rate` gives, for
    counts (``successes`` of ``n`` runs) rather than outcomes, and vectorised (arrays of counts give arrays of
    bounds; scalars give Python floats).

    Wilson (1927), "Probable inference, the law of succession, and statistical inference", JASA 22:209-212;
    recommended at small n over the Wald and exact intervals by Brown, Cai & DasGupta (2001), Statistical
    Science 16:101-133. Exactly 0 with no success and 1 with no failure; never zero width. ``successes`` must
    be whole numbers in ``[0, n]``, ``n >= 1``, ``confidence`` in (0, 1).
    """
    z = _z(confidence)
    k, n_arr = _binomial_counts("successes", successes, "n", n)
    low, high = _wilson(k, n_arr, z)
    scalar = low.ndim == 0
    return _plain(low, scalar), _plain(high, scalar)


def newcombe_difference(k1, n1, k2, n2, confidence: float = 0.95) -> dict:
    """Newcombe's hybrid score interval for the difference of two independent proportions ``p1 - p2``
    (``k1`` of ``n1`` runs against ``k2`` of ``n2``).

    Method 10 of Newcombe (1998), "Interval estimation for the difference between independent proportions:
    comparison of eleven methods", Statistics in Medicine 17:873-890: with ``[l_i, u_i]`` the Wilson interval of
    ``p_i``, the bounds are ``d - sqrt((p1 - l1)^2 + (u2 - p2)^2)`` and ``d + sqrt((u1 - p1)^2 + (p2 - l2)^2)``,
    ``d = p1 - p2``. It matches that paper's Table II (tests/test_stats_intervals.py) and, unlike the bootstrap of
    two samples that all scored 0, is not degenerate: 0 of 29 against 0 of 10 is about ``[-0.28, 0.12]``.

    Returns ``{"estimate", "ci_low", "ci_high", "n_x", "n_y", "successes_x", "successes_y"}`` (``n_x, n_y``:
    the runs on each side, as :func:`probability_of_improvement` names them, so a ledger prints ``n=29 vs 10``).
    Arrays of counts give arrays (one interval each; used by :mod:`otta_lib.coverage`), scalars plain numbers.
    Counts must be whole numbers with ``0 <= k <= n`` and ``n >= 1``; ``confidence`` in (0, 1).
    """
    z = _z(confidence)
    k1a, n1a = _binomial_counts("k1", k1, "n1", n1)
    k2a, n2a = _binomial_counts("k2", k2, "n2", n2)
    try:
        k1a, n1a, k2a, n2a = np.broadcast_arrays(k1a, n1a, k2a, n2a)
    except ValueError:
        raise ValueError(f"the counts of the two sides have shapes {k1a.shape} and {k2a.shape}, "
                         "which do not match") from None
    l1, u1 = _wilson(k1a, n1a, z)
    l2, u2 = _wilson(k2a, n2a, z)
    p1, p2 = k1a / n1a, k2a / n2a
    d = p1 - p2
    low = np.clip(d - np.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2), -1.0, 1.0)
    high = np.clip(d + np.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2), -1.0, 1.0)
    scalar = d.ndim == 0

    def count(v):
        return int(v) if scalar else v

    return dict(estimate=_plain(d, scalar), ci_low=_plain(low, scalar), ci_high=_plain(high, scalar),
                n_x=count(n1a), n_y=count(n2a), successes_x=count(k1a), successes_y=count(k2a))


def _one_task(name: str, scores) -> np.ndarray:
    """One task's per-run scores as a 1-D float array (``(runs,)`` or ``(runs, 1)``), or a ValueError naming it."""
    try:
        arr = np.asarray(scores, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"scores of {name!r} are not numeric: {err}") from None
    if arr.ndim == 2 and arr.shape[1] == 1:
        arr = arr[:, 0]
    if arr.ndim != 1:
        raise ValueError(f"{name} must be one task's per-run scores, one task at a time: a (runs,) or (runs, 1) "
                         f"array, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} is empty: give at least one run's score")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN in {int(np.isnan(arr).sum())} of {arr.size} runs; drop them first")
    if np.isinf(arr).any():
        raise ValueError(f"{name} contains infinite values")
    return arr


def _poi_score_variance(theta: np.ndarray, m: int, n: int) -> np.ndarray:
    """Newcombe's (2006) method-5 variance of the Mann-Whitney estimate at ``theta``: Hanley & McNeil's (1982)
    formula, its ``Q1, Q2`` from the exponential model, with both sample sizes there replaced by ``(m+n)/2``."""
    big_n = (m + n) / 2 - 1
    return theta * (1 - theta) * (1 + big_n * ((1 - theta) / (2 - theta) + theta / (1 + theta))) / (m * n)


#: Bisection steps for the score bounds: 2**-64 of [0, 1] is below a double's resolution there.
_BISECTIONS = 64


def _poi_score_bounds(theta, m: int, n: int, z: float) -> tuple[np.ndarray, np.ndarray]:
    """The bounds of Newcombe's (2006) method-5 interval for each estimate in ``theta`` (``m`` vs ``n`` runs): the
    roots of ``|theta_hat - t| = z sqrt(V(t))`` either side of ``theta_hat``, by bisection on all at once.

    The invariant is the sign at each end of the bracket (the distance above the error bar on the near side,
    below it on the far side), so at ``theta_hat = 0`` the lower bound stays exactly 0 and at 1 the upper 1.
    """
    theta = np.asarray(theta, dtype=float)
    low_in, low_out = theta.copy(), np.zeros_like(theta)   # below theta_hat: inside the interval / outside it
    high_in, high_out = theta.copy(), np.ones_like(theta)
    for _ in range(_BISECTIONS):
        mid = (low_in + low_out) / 2
        outside = theta - mid > z * np.sqrt(_poi_score_variance(mid, m, n))
        low_out, low_in = np.where(outside, mid, low_out), np.where(outside, low_in, mid)
        mid = (high_in + high_out) / 2
        outside = mid - theta > z * np.sqrt(_poi_score_variance(mid, m, n))
        high_out, high_in = np.where(outside, mid, high_out), np.where(outside, high_in, mid)
    return low_in, high_in


def poi_score_interval(x, y, *, confidence: float = 0.95) -> dict:
    """P(X > Y) for one task (the Mann-Whitney estimate ``U / (n_x n_y)``, ties counting 1/2: the estimate of
    :func:`probability_of_improvement`) with Newcombe's score interval, which holds at the project's n where the
    percentile bootstrap does not.

    The interval is method 5 of Newcombe (2006), "Confidence intervals for an effect size measure based on the
    Mann-Whitney statistic. Part 2: asymptotic methods and evaluation", Statistics in Medicine 25:559-573: the
    values ``t`` with ``|theta_hat - t| <= z sqrt(V(t))``, ``V`` the Hanley-McNeil variance evaluated at ``t``
    itself (as Wilson's interval evaluates ``p(1-p)`` at ``p``) with ``N = (n_x + n_y)/2`` in place of both
    sizes. Why this one:

    - the percentile bootstrap of 3 vs 3 runs has few distinct resamples, and at complete separation (every run
      of X above every run of Y, common at this n) it is the zero-width ``[1, 1]``;
    - Brunner-Munzel's interval estimates the variance from the placements, which is 0 at complete separation:
      zero width again, exactly where it matters;
    - an exact permutation test is exact only for H0 "X and Y have one distribution" (P = 1/2); inverting it
      into an interval needs a model (a location shift) under which other values of P are tested, and then
      bounds the shift, not P. :func:`poi_permutation_test` gives that test's exact p-value beside this interval;
    - the score interval is never zero width (at ``theta_hat = 1`` it is ``[0.501, 1]`` over 3 vs 3, ``[0.64, 1]``
      over 5 vs 5), stays in [0, 1], and Newcombe found its coverage the closest to nominal of his methods;
      :mod:`otta_lib.coverage` measures it on this project's n and kinds of data. Being asymptotic it can be
      bolder than the exact test at the smallest n: 3 vs 3 separated just excludes 1/2, where the exact
      two-sided p-value is 0.1.

    ``x``, ``y``: one task's per-run scores, ``(runs,)`` or ``(runs, 1)``, higher better (negate efficiencies),
    no NaN. Returns ``{"estimate", "ci_low", "ci_high", "n_x", "n_y"}`` (plain numbers).
    """
    z = _z(confidence)
    xa, ya = _one_task("x", x), _one_task("y", y)
    theta = _poi(xa[:, None], ya[:, None])
    low, high = _poi_score_bounds(np.array(theta), len(xa), len(ya), z)
    return dict(estimate=theta, ci_low=float(low), ci_high=float(high), n_x=len(xa), n_y=len(ya))


_ALTERNATIVES = ("two-sided", "greater", "less")


def _check_test_args(alternative, resamples, seed) -> None:
    if alternative not in _ALTERNATIVES:
        raise ValueError(f"alternative must be one of {list(_ALTERNATIVES)}, got {alternative!r}")
    if isinstance(resamples, bool) or not isinstance(resamples, (int, np.integer)) or resamples < 1:
        raise ValueError(f"resamples must be a positive integer, got {resamples!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not (0 <= seed < 2**32):
        raise ValueError(f"seed must be an integer in [0, 2**32), got {seed!r}")


def _poi_along(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    """P(X > Y) along ``axis`` of batched samples (ties 1/2): the statistic scipy's permutation test permutes."""
    x, y = np.moveaxis(x, axis, -1), np.moveaxis(y, axis, -1)
    gt = (x[..., :, None] > y[..., None, :]).mean(axis=(-2, -1))
    eq = (x[..., :, None] == y[..., None, :]).mean(axis=(-2, -1))
    return gt + 0.5 * eq


def poi_permutation_test(x, y, *, alternative: str = "two-sided", resamples: int = 9999, seed: int = 0) -> dict:
    """A permutation test of "X and Y are one distribution" (so P(X > Y) = 1/2) on the estimate of
    :func:`probability_of_improvement` for one task; exact at the project's n.

    The runs are pooled and every split into ``n_x`` and ``n_y`` runs is enumerated when there are at most
    ``resamples`` splits (``C(n_x + n_y, n_x)``: 252 for 5 vs 5, exact at the default; 184,756 for 10 vs 10,
    exact with ``resamples=200_000``), which is the exact Wilcoxon-Mann-Whitney test, valid with ties (the
    statistic counts them 1/2); otherwise ``resamples`` random splits from ``seed``, whose p-value
    ``(count + 1) / (resamples + 1)`` is never below ``1 / (resamples + 1)`` (numpy's global generator is left
    alone). ``alternative``: ``"greater"`` (X better),
    ``"less"`` or ``"two-sided"`` (twice the smaller tail, at most 1). scipy.stats.permutation_test does the
    counting. Note what it tests: identical distributions, not P = 1/2 alone; two agents with equal P(X > Y) but
    different spreads can be rejected. For the size of the effect use :func:`poi_score_interval`.

    Returns ``{"estimate", "p_value", "n_x", "n_y", "exact"}``.
    """
    from scipy.stats import permutation_test

    _check_test_args(alternative, resamples, seed)
    xa, ya = _one_task("x", x), _one_task("y", y)
    exact = math.comb(len(xa) + len(ya), len(xa)) <= resamples
    res = permutation_test((xa, ya), _poi_along, permutation_type="independent", vectorized=True,
                           n_resamples=np.inf if exact else int(resamples), alternative=alternative,
                           rng=np.random.default_rng(int(seed)))
    return dict(estimate=_poi(xa[:, None], ya[:, None]), p_value=float(res.pvalue), n_x=len(xa), n_y=len(ya),
                exact=bool(exact))


def _signed_rank_along(d: np.ndarray, axis: int = -1) -> np.ndarray:
    """Wilcoxon's T+ along ``axis``: the sum of the (mid)ranks of ``|d|`` over the positive differences."""
    from scipy.stats import rankdata

    return np.sum(rankdata(np.abs(d), axis=axis) * (d > 0), axis=axis)


def paired_improvement(a, b, *, confidence: float = 0.95, alternative: str = "two-sided", resamples: int = 9999,
                       seed: int = 0) -> dict:
    """A compares with B seed for seed: the fraction of seeds on which A beats B, with the sign test, Wilcoxon's
    signed-rank test and a Wilson interval, for a paired design.

    Use it where run ``i`` of A and run ``i`` of B share everything but the agent, and above all where the two
    are identical by construction on some seeds (a WorldCloner that never freezes is PPO, seed for seed):
    comparing them as two independent samples counts those identical pairs as evidence of nothing in a
    needlessly noisy way, and treats the shared seed as independent. A seed on which the two are exactly equal
    (a tie) says nothing about which is better and is left out of the decision, as the sign test does (Conover,
    "Practical Nonparametric Statistics", 3rd ed., section 3.4): ``estimate`` is ``wins / (wins + losses)``, the
    probability that A beats B on a seed where they differ, with Wilson's interval over those ``n_runs`` seeds
    (:func:`wilson_interval`; ``nan`` when every pair ties). ``sign_p_value`` is the exact binomial test of that
    probability against 1/2; ``wilcoxon_p_value`` the exact signed-rank test (Wilcoxon 1945) of "the difference
    is symmetric about 0", by enumerating the sign flips of the untied differences (at most ``resamples`` of
    them, else that many random flips from ``seed``), with midranks for tied ``|d|``. Both are 1.0 when every
    pair ties. ``alternative``: ``"greater"`` (A better), ``"less"``, ``"two-sided"``.

    ``a``, ``b``: one task's per-run scores in seed order, the same number of runs, higher better. Returns
    ``{"estimate", "ci_low", "ci_high", "n_runs", "n_pairs", "wins", "losses", "ties", "sign_p_value",
    "wilcoxon_p_value"}``.
    """
    from scipy.stats import binomtest, permutation_test

    z = _z(confidence)
    _check_test_args(alternative, resamples, seed)
    aa, ba = _one_task("a", a), _one_task("b", b)
    if len(aa) != len(ba):
        raise ValueError(f"a and b must have the same number of runs (one pair per seed), got {len(aa)} and {len(ba)}")
    d = aa - ba
    wins, losses = int((d > 0).sum()), int((d < 0).sum())
    untied = wins + losses
    out = dict(estimate=math.nan, ci_low=math.nan, ci_high=math.nan, n_runs=untied, n_pairs=len(d), wins=wins,
               losses=losses, ties=len(d) - untied, sign_p_value=1.0, wilcoxon_p_value=1.0)
    if untied == 0:
        return out
    low, high = _wilson(np.int64(wins), np.int64(untied), z)
    sign_p = float(binomtest(wins, untied, 0.5, alternative=alternative).pvalue)
    nonzero = d[d != 0]
    if untied == 1:
        # Two sign flips, the observed one the more extreme in its own direction (scipy's permutation_test needs
        # at least two observations): p = 1/2 one-sided in the observed direction, else 1.
        toward = (alternative == "greater" and nonzero[0] > 0) or (alternative == "less" and nonzero[0] < 0)
        out.update(estimate=float(wins), ci_low=float(low), ci_high=float(high), sign_p_value=sign_p,
                   wilcoxon_p_value=0.5 if toward else 1.0)
        return out
    exact = 2 ** untied <= resamples
    signed_rank = permutation_test((nonzero,), _signed_rank_along, permutation_type="samples", vectorized=True,
                                   n_resamples=np.inf if exact else int(resamples), alternative=alternative,
                                   rng=np.random.default_rng(int(seed)))
    out.update(estimate=wins / untied, ci_low=float(low), ci_high=float(high), sign_p_value=sign_p,
               wilcoxon_p_value=float(signed_rank.pvalue))
    return out


def excludes_null(ci_low, ci_high, null):
    """Whether an interval decides against ``null``: it lies strictly on one side of it **and has width**.

    The decision rule :mod:`otta_lib.coverage` counts (a "decision" in :func:`otta_lib.coverage.runs_needed`)
    and the one a verdict on a comparison should use: a zero-width interval (``[0.5, 0.5]``, ``[1, 1]``: a
    bootstrap over runs that all scored the same) is never decisive, whichever side of ``null`` it lies, and
    neither is a missing one (``nan``) or one that touches ``null``. Vectorised: arrays of bounds give a boolean
    array, scalars a Python bool. A low bound above its high bound is a ValueError.
    """
    low, high = np.asarray(ci_low, dtype=float), np.asarray(ci_high, dtype=float)
    if isinstance(null, bool) or not isinstance(null, (int, float, np.integer, np.floating)) or not math.isfinite(null):
        raise ValueError(f"null must be a finite number (the value of no effect), got {null!r}")
    inverted = low > high  # False where either is nan
    if np.any(inverted):
        raise ValueError(f"ci_low is above ci_high ({ci_low!r} > {ci_high!r})")
    out = (high > low) & ((low > null) | (high < null))
    return bool(out) if out.ndim == 0 else out


# --------------------------------------------------------------------------------------------------------------
# rank agreement with a fixed reference (issue 38, point 5)


#: The aggregates :func:`kendall_tau_to_reference` ranks the agents by, each for a block of resamples
#: ``(resamples, runs)`` of one agent's runs. Not ``"median"``: :data:`METRICS`' median is rliable's median of
#: per-task means, which over one task is the mean, and a caller naming it would not get a median.
_RANK_AGGREGATES: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "iqm": _iqm_of_each,
    "mean": lambda r: np.mean(r, axis=1),
}

#: The fewest agents a rank correlation is computed over: over two it is +1 or -1, a coin flip.
MIN_AGENTS = 3

#: The smallest number of runs per agent from which :func:`kendall_tau_to_reference`'s percentile interval
#: covers the truth in at least 90% of simulated studies for every process of tests/test_rank_agreement.py
#: (8 and 11 agents, per-agent means spread as this project's are, 3 to 30 runs per agent). ``None``: at none
#: of them -- with agents whose true aggregates lie closer together than a few runs can tell apart, our τ is
#: pulled towards 0 and its bootstrap (which resamples those same few runs) is pulled further, so the interval
#: misses a true agreement that exists. Read the interval there as "what our seeds would give again", not as a
#: bound on the true τ. :func:`kendall_tau_to_reference`'s ``p_value_unrelated`` (a permutation test over the
#: agents: exact, or over random pairings) is valid at any n.
KENDALL_TAU_MIN_RUNS: int | None = None


def _tau_b_along(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    """Kendall's τ-b along ``axis`` of batched ``x`` and ``y`` (broadcast against each other): (concordant -
    discordant pairs) / sqrt((pairs - pairs tied in x)(pairs - pairs tied in y)), scipy's ``kendalltau``
    (``variant="b"``) for every batch at once; ``nan`` where a side ties every pair. One kernel for the bootstrap
    (rows of our resampled aggregates against the fixed reference) and the permutation test."""
    x, y = np.moveaxis(np.asarray(x, dtype=float), axis, -1), np.moveaxis(np.asarray(y, dtype=float), axis, -1)
    i, j = np.triu_indices(x.shape[-1], 1)
    sx, sy = np.sign(x[..., i] - x[..., j]), np.sign(y[..., i] - y[..., j])
    pairs = len(i)
    den = np.sqrt((pairs - np.count_nonzero(sx == 0, axis=-1)) * (pairs - np.count_nonzero(sy == 0, axis=-1)))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, np.sum(sx * sy, axis=-1) / np.where(den > 0, den, 1.0), np.nan)


def _reference_values(reference) -> dict:
    if isinstance(reference, pd.Series):
        reference = reference.to_dict()
    if not isinstance(reference, Mapping) or not reference:
        raise ValueError(f"reference must be a non-empty dict of agent -> the reference's number for it, got "
                         f"{type(reference).__name__}")
    out = {}
    for agent, v in reference.items():
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ValueError(f"reference[{agent!r}] must be a number (nan: missing), got {v!r}")
        if math.isinf(v):
            raise ValueError(f"reference[{agent!r}] is infinite; give a finite number, or nan where it is missing")
        out[agent] = float(v)
    return out


def kendall_tau_to_reference(
    ours: Mapping[str, Sequence[float]],
    reference: Mapping[str, float],
    *,
    aggregate: str = "iqm",
    reps: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
    min_runs: int = MIN_RUNS,
    min_agents: int = MIN_AGENTS,
    nan_policy: str = "omit",
    alternative: str = "two-sided",
    resamples: int = 9999,
) -> dict:
    """Kendall's τ between our per-agent aggregate and a fixed reference ranking (a thesis's per-agent numbers),
    with a percentile-bootstrap interval that carries the sampling uncertainty of our runs, and an exact test of
    "the two rankings are unrelated".

    ``ours``: agent -> that agent's per-run values on one metric and task (1-D, or ``(runs, 1)``); ``reference``:
    agent -> the reference's number for that agent (a dict or a pandas Series), taken as fixed -- the reference's
    own uncertainty (the thesis's seeds) is not in the interval. Both in the same direction (an efficiency
    against an efficiency); τ > 0 means the two orders agree.

    - **Agents compared**: those in both, with a finite reference and at least one run. Any other agent of
      either side is ``dropped`` (named, sorted) and ``n_agents`` says how many remain. ``nan_policy``:
      ``"omit"`` (default) leaves out NaN runs (the metric undefined on that run; an agent with none left is
      dropped), ``"raise"`` rejects them. Infinite values are a ``ValueError``.
    - **Estimate**: τ-b (``scipy.stats.kendalltau``'s default) of the agents' ``aggregate`` (``"iqm"``: the
      25% trimmed mean of :func:`iqm`; or ``"mean"``) against the reference. τ-b counts ties on either side (the
      thesis printing one number for several agents) as neither agreement nor disagreement and scales by the
      untied pairs. ``nan`` with fewer than ``min_agents`` (at least 3) agents, or where a side ties every pair.
    - **Interval**: a stratified bootstrap over runs within each agent: each of ``reps`` resamples draws every
      agent's runs with replacement (agents in sorted order, from ``numpy.random.default_rng(seed)``; numpy's
      global generator is left alone), recomputes each agent's aggregate and τ-b against the same reference;
      the bounds are the percentiles at (1 - ``confidence``)/2 and its complement. ``nan`` bounds, and ``why``,
      where any compared agent has fewer than ``min_runs`` runs (the bootstrap cannot see the spread of one or
      two runs, so that agent's rank would look certain) or a resample ties every pair. Valid only from
      :data:`KENDALL_TAU_MIN_RUNS` runs per agent (``None``: at none the coverage simulation tried); below, it
      is what our seeds would give again, not a bound on the true τ.
    - **Test**: ``p_value_unrelated`` is the p-value of H0 "our order of the agents is a random permutation of
      the reference's" (τ = 0) over the agents, our aggregates taken as they are: Kendall's exact null
      distribution (scipy, ``method="exact"``) without ties, else a permutation test of τ-b over pairings of
      the reference with our aggregates (every one of the ``n_agents!`` when at most ``resamples``, else that
      many random ones from ``seed``), ``p_exact`` saying which. ``alternative``: ``"two-sided"``,
      ``"greater"`` (agreement) or ``"less"``. It answers "could chance give a τ this large over this many
      agents", which the interval does not, and holds at any number of agents and runs.

    Returns ``{"estimate", "ci_low", "ci_high", "n_agents", "n_runs"`` (the fewest runs of a compared agent, 0
    with none), ``"agents"``, ``"dropped"``, ``"p_value_unrelated"``, ``"p_exact"``, ``"why"`` (empty when
    every number is there), ``"interval"`` (``"kendall_tau_bootstrap"``)``}``. Bad input is a ``ValueError``
    naming the value and what is allowed.
    """
    from scipy.stats import kendalltau, permutation_test

    if not isinstance(ours, Mapping) or not ours:
        raise ValueError(f"ours must be a non-empty dict of agent -> that agent's per-run values, got "
                         f"{type(ours).__name__}")
    ref = _reference_values(reference)
    if aggregate not in _RANK_AGGREGATES:
        raise ValueError(f"aggregate must be one of {list(_RANK_AGGREGATES)}, got {aggregate!r}")
    _check_common(reps, seed, confidence)
    min_runs = _check_min_runs(min_runs)
    if isinstance(min_agents, bool) or not isinstance(min_agents, (int, np.integer)) or min_agents < MIN_AGENTS:
        raise ValueError(f"min_agents must be an integer >= {MIN_AGENTS} (τ over two agents is +1 or -1), "
                         f"got {min_agents!r}")
    if nan_policy not in ("raise", "omit"):
        raise ValueError(f"nan_policy must be 'raise' or 'omit', got {nan_policy!r}")
    _check_test_args(alternative, resamples, seed)

    runs = {}
    for agent, raw in ours.items():
        try:
            v = np.asarray(raw, dtype=float)
        except (TypeError, ValueError) as err:
            raise ValueError(f"runs of {agent!r} are not numeric: {err}") from None
        if v.ndim == 2 and v.shape[1] == 1:
            v = v[:, 0]
        if v.ndim != 1:
            raise ValueError(f"runs of {agent!r} must be one value per run, (runs,) or (runs, 1), got shape {v.shape}")
        if np.isinf(v).any():
            raise ValueError(f"runs of {agent!r} contain infinite values")
        if np.isnan(v).any() and nan_policy == "raise":
            raise ValueError(f"runs of {agent!r} contain NaN in {int(np.isnan(v).sum())} of {v.size} runs; "
                             "drop them or pass nan_policy='omit'")
        runs[agent] = v[~np.isnan(v)]
    agents = sorted((a for a in runs if a in ref and runs[a].size and not math.isnan(ref[a])), key=str)
    dropped = sorted((set(runs) | set(ref)) - set(agents), key=str)
    fewest = min((runs[a].size for a in agents), default=0)
    out = dict(estimate=math.nan, ci_low=math.nan, ci_high=math.nan, n_agents=len(agents), n_runs=int(fewest),
               agents=tuple(agents), dropped=tuple(dropped), p_value_unrelated=math.nan, p_exact=False, why="",
               interval="kendall_tau_bootstrap")
    if len(agents) < min_agents:
        out["why"] = f"{len(agents)} agent(s) on both sides: τ needs at least {min_agents}"
        return out
    kernel = _RANK_AGGREGATES[aggregate]
    x = np.array([kernel(runs[a][None])[0] for a in agents])
    y = np.array([ref[a] for a in agents])
    for side, values in (("our", x), ("the reference's", y)):
        if np.all(values == values[0]):
            out["why"] = f"{side} values tie every agent: τ is undefined"
            return out
    tied = len(np.unique(x)) < len(x) or len(np.unique(y)) < len(y)
    if not tied:
        res = kendalltau(x, y, method="exact", alternative=alternative)
        out.update(estimate=float(res.statistic), p_value_unrelated=float(res.pvalue), p_exact=True)
    else:  # Kendall's exact distribution assumes no ties: permute the pairings instead
        exact = math.factorial(len(agents)) <= resamples
        # one sample, the reference closed over: scipy permutes every sample given, and (k!)**2 pairings of two
        # would only repeat the k! distinct ones (and not fit in memory from 7 agents)
        res = permutation_test((x,), lambda a, axis=-1: _tau_b_along(np.moveaxis(a, axis, -1), y), permutation_type="pairings",
                               vectorized=True,
                               n_resamples=np.inf if exact else int(resamples), alternative=alternative,
                               rng=np.random.default_rng(int(seed)))
        out.update(estimate=float(kendalltau(x, y).statistic), p_value_unrelated=float(res.pvalue),
                   p_exact=bool(exact))

    short = [a for a in agents if runs[a].size < min_runs]
    if short:
        out["why"] = f"no CI: fewer than {min_runs} runs for {', '.join(map(str, short))}"
        return out
    rng = np.random.default_rng(seed)
    boot = np.stack([kernel(runs[a][rng.integers(runs[a].size, size=(int(reps), runs[a].size))]) for a in agents],
                    axis=1)
    taus = _tau_b_along(boot, y[None])
    if np.isnan(taus).any():
        out["why"] = f"no CI: {int(np.isnan(taus).sum())} resample(s) tie every agent"
        return out
    alpha = (1.0 - confidence) / 2
    low, high = np.percentile(taus, [100 * alpha, 100 * (1 - alpha)])
    out.update(ci_low=float(low), ci_high=float(high))
    return out
