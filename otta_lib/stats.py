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
    "shortcut_discovery_rate",
    "adaptive_frequency",
    "format_ci",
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
    the runs left differ between tasks. Returns columns ``<task>, algorithm, metric, estimate, ci_low,
    ci_high, n_x, n_y`` (runs compared), ``runs_x, runs_y`` (runs before conditioning) and ``conditioned_on``
    (:func:`conditioning_label`); the estimate is ``nan`` where a side has no run left, the bounds ``nan`` where
    a side has fewer than ``min_runs``.
    """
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
            if len(x) and len(y):
                p = probability_of_improvement(x[:, None], y[:, None], reps=reps, seed=seed,
                                               confidence=confidence, min_runs=min_runs)
            else:
                p = dict(estimate=math.nan, ci_low=math.nan, ci_high=math.nan, n_x=len(x), n_y=len(y))
            rows.append({task: t, "algorithm": a, "metric": value, **p, "runs_x": total(a),
                         "runs_y": total(baseline), "conditioned_on": _CONDITION_WORDS[on_t]})
    return pd.DataFrame(rows, columns=[task, "algorithm", "metric", "estimate", "ci_low", "ci_high", "n_x", "n_y",
                                       "runs_x", "runs_y", "conditioned_on"])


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
    kept = []
    for v in list(outcomes):
        if v is None or (isinstance(v, (float, np.floating)) and math.isnan(v)):
            continue
        if not isinstance(v, (bool, np.bool_)) and v not in (0, 1):
            raise ValueError(f"outcomes must be booleans (or None for undefined), got {v!r}")
        kept.append(bool(v))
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
    ``estimate, ci_low, ci_high`` and ``conditioned_on``; ``nan`` estimate where no run is left.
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
                     "old_solution": int(left_out.sum()), "n_runs": r["n_runs"], "estimate": r["estimate"],
                     "ci_low": r["ci_low"], "ci_high": r["ci_high"],
                     "conditioned_on": _CONDITION_WORDS[("source",)]})
    return pd.DataFrame(rows, columns=by + ["runs", "converged_source", "old_solution", "n_runs", "estimate",
                                            "ci_low", "ci_high", "conditioned_on"])


def format_ci(estimate, ci_low=None, ci_high=None, n=None, *, digits: int = 3, min_runs: int = MIN_RUNS) -> str:
    """One table cell: ``"0.912 [0.88, 0.94] (n=5)"``; ``"0.912 (n=2, no CI)"`` under ``min_runs`` runs or
    without bounds; ``"undefined (n=5)"`` for a ``nan`` estimate over runs; ``"— (n=0)"`` with no run.

    ``estimate`` may instead be a row (mapping / Series) of :func:`aggregate` (``estimate, ci_low, ci_high,
    n_runs``) or :func:`probability_of_improvement` / :func:`probability_of_improvement_over` (``n_x, n_y``:
    printed ``n=4 vs 5``, the smaller deciding whether a CI is shown). ``n`` is required: an interval is
    never printed without the count it rests on.
    """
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

    est = math.nan if estimate is None else float(estimate)
    if math.isnan(est):
        return f"— ({n_text})" if min(counts) == 0 else f"undefined ({n_text})"
    bounds = [math.nan if v is None else float(v) for v in (ci_low, ci_high)]
    if min(counts) < min_runs or any(math.isnan(b) for b in bounds):
        return f"{num(est)} ({n_text}, no CI)"
    return f"{num(est)} [{num(bounds[0])}, {num(bounds[1])}] ({n_text})"
