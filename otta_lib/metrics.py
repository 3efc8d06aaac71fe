"""OTTA metrics over one run's episode table.

Every function takes the episode table of **one run** (a :class:`pandas.DataFrame`, one row per finished
episode; schema in ``DESIGN.md``) and returns one number, whose exact definition is in its docstring. The
columns read are ``episode, env_step, phase, ret, length, policy_updates`` (required) and ``eval, eval_mode``
(optional: a table without them is taken to hold training episodes only). A ``run_id`` column with more than
one value is an error: these are per-run metrics.

Conventions shared by all metrics
---------------------------------
* **Order.** Rows are sorted internally by ``(eval, env_step, episode, ret)``, so the result never depends on
  the order of the rows (the trailing ``ret`` key only breaks exact ties, e.g. several evaluation episodes
  logged at the same step).
* **Curves.** ``episodes="train"`` (default) uses the training episodes (``eval == False``);
  ``episodes="eval"`` uses the periodic evaluation episodes, of one ``eval_mode`` (a table holding both
  ``"deterministic"`` and ``"stochastic"`` evaluations needs ``eval_mode=`` chosen, mixing them is an error).
  The x-axis is always ``env_step`` (for evaluation rows: the training step at which the evaluation ran).
* **Phases.** ``phase="post"`` names the target task; its *source* is the phase just before it, phases being
  ordered by their first training episode (``pre`` -> ``post``, or ``post1`` -> ``post2`` for sequences).
* **Injection point** (:func:`injection_step`): the ``env_step`` at the end of the last training episode of
  the source phase, which is the step at which the first target-phase episode began. Functions measuring
  from it take ``injection_step=`` to override it (the runner knows the exact point; with vector envs, where
  pre-novelty episodes of other sub-environments may still finish after the switch, the default can be late
  by up to one episode).
* **Smoothing.** A *trailing* (causal) moving average of the per-episode returns over ``window`` episodes
  (default 10, chapter 6's "10-step moving average"), computed within a phase (it restarts at the injection
  point, so the post-novelty curve never averages in pre-novelty episodes) and defined only once
  ``min_periods`` (default: ``window``) episodes of the phase are in the window -- except Tr-AUC's target curve,
  which, like the thesis's plotted curve, is defined from the phase's first episode (:func:`transfer_auc`).
* **Asymptote** (also *plateau*). The mean raw return of the last ``last_n`` (default 10) episodes of a phase.
  The source task's "final performance" in resilience and Tr-AUC is this plateau of the source phase
  (``source_level="plateau"``, default), not the maximum of the smoothed curve, which sits above the plateau by
  the noise of a 10-episode mean (``source_level="max_smoothed"`` keeps that older reading).
* **No adaptation** (:func:`no_adaptation_performance`). What the *pre-novelty policy* scores in the new
  environment before any post-novelty policy update: "the old solution". Efficiency metrics are undefined
  (``nan``) where the old solution already meets their threshold (``old_solution="undefined"``, default), e.g. on
  a shortcut novelty whose old path still works; :func:`shortcut_discovery` reports what those runs *can* say.
* **Undefined cases.** A metric of the target task on a run with no target-phase episodes, a curve that never
  reaches its target, or a phase shorter than ``last_n`` episodes gives ``nan`` (documented per function).
  NaN or infinite values in ``ret`` or the step columns, a missing column, or a bad keyword value raise
  :class:`ValueError` naming the column or value: a silently wrong number is never returned.

Where the thesis's original code differed
-----------------------------------------
* It smoothed with stable-baselines3's ``ep_rew_mean``, a 100-episode moving mean of training returns that
  also runs across the injection point; here the window is a parameter (default 10) and restarts at it.
* It used *centred* rolling windows (``rolling(..., center=True)``), which look up to half a window into the
  future and so make a curve "reach" a level early; here windows are trailing.
* Its "interquartile mean" took an asymmetric slice of the sorted runs; :mod:`otta_lib.stats` uses rliable's
  IQM (``scipy.stats.trim_mean(x, 0.25)``, symmetric).
* It reported the spread (standard deviation) of bootstrap draws and called it a confidence interval;
  :mod:`otta_lib.stats` reports percentile bootstrap confidence intervals.
* Its Tr-AUC target term was the mean of ``ep_rew_mean`` logged once per rollout, i.e. sampled every fixed
  number of env steps: up to that sampling, the area per env step under the curve the thesis's figures plot (the
  mean return of recent episodes against env steps), which weighs episodes neither equally nor by their length.
  Here the default target term is that area, computed exactly from the episode ends, with a trailing
  ``window``-episode mean that restarts at the injection (:func:`transfer_auc`, ``weighting="curve"``,
  "area under the plotted curve"). The step-weighted (``"steps"``) and episode-weighted (``"episodes"``) means
  of the raw target returns are kept as named variants, and :func:`run_summary` records the weighting in its
  ``transfer_auc_weighting`` column so every table can say which.
"""

from __future__ import annotations

import math
from typing import Iterable, Mapping

import numpy as np
import pandas as pd

__all__ = [
    "REQUIRED_COLUMNS",
    "injection_step",
    "smoothed_returns",
    "asymptotic_performance",
    "adaptive_efficiency",
    "update_efficiency",
    "convergence_efficiency",
    "one_shot_performance",
    "resilience",
    "transfer_auc",
    "transfer_auc_label",
    "TRANSFER_AUC_WEIGHTINGS",
    "SOURCE_LEVELS",
    "no_adaptation_performance",
    "old_path_return",
    "shortcut_discovery",
    "converged",
    "adaptive_frequency",
    "run_summary",
    "curve_on_grid",
    "prepare",
]

REQUIRED_COLUMNS = ("episode", "env_step", "phase", "ret", "length", "policy_updates")
_STEP_COLUMNS = ("episode", "env_step", "length", "policy_updates")
_SORT_KEYS = ["eval", "env_step", "episode", "ret"]
#: Columns that name the run; a prepared table keeps them, so that it still says which run it is.
_RUN_COLUMNS = ("run_id", "experiment", "env_id", "novelty", "agent", "seed", "scale")
_PREPARED = "_otta_metrics_prepared"

#: Tr-AUC target-term weightings and the words a table uses for them; "curve" is the thesis's (the default).
TRANSFER_AUC_WEIGHTINGS = {
    "curve": "area under the plotted curve",
    "steps": "step-weighted",
    "episodes": "episode-weighted",
}
#: How the source task's "final performance" is read (resilience's P, Tr-AUC's max(r_S)).
SOURCE_LEVELS = ("plateau", "max_smoothed")
_OLD_SOLUTION = ("undefined", "measure")
_NO_ADAPT = ("auto", "eval", "train")


# --------------------------------------------------------------------------------------------------------------
# validation and preparation


def _check_int(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_fraction(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or not (0 < value <= 1):
        raise ValueError(f"{name} must be a number in (0, 1], got {value!r}")
    return float(value)


def _check_finite_number(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _check_choice(name: str, value, choices) -> str:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")
    return value


def _min_periods(window: int, min_periods) -> int:
    window = _check_int("window", window)
    if min_periods is None:
        return window
    min_periods = _check_int("min_periods", min_periods)
    if min_periods > window:
        raise ValueError(f"min_periods must be <= window ({window}), got {min_periods!r}")
    return min_periods


def prepare(table) -> pd.DataFrame:
    """Validate one run's episode table and return it sorted, with ``eval``/``eval_mode`` filled in, marked so
    that every metric here takes it without validating and sorting it again. It keeps the columns the metrics
    read and those that name the run (``run_id``, ``agent``, ``seed``, ...); others, such as ``wall_s``, are left out.

    Each metric validates the table it is given, which is most of its cost on a long run; compute several
    metrics of one run from ``prepare(table)`` to pay it once. The mark holds for the very frame returned: a
    copy, a slice or a concatenation of it is validated afresh. Do not modify the returned frame in place.
    Raises what every metric raises for a bad table.
    """
    df = _prepare(table)  # a frame this returned is returned as it is
    df.attrs[_PREPARED] = id(df)
    return df


def _prepare(table) -> pd.DataFrame:
    """Validate one run's episode table and return a sorted copy with ``eval``/``eval_mode`` filled in (the
    frame itself when :func:`prepare` returned it)."""
    if not isinstance(table, pd.DataFrame):
        raise TypeError(f"expected an episode table (pandas.DataFrame), got {type(table).__name__}")
    # pandas copies attrs into every frame derived from this one, so the mark names the frame it was set on
    if table.attrs.get(_PREPARED) == id(table):
        return table
    missing = [c for c in REQUIRED_COLUMNS if c not in table.columns]
    if missing:
        raise ValueError(f"episode table is missing required column(s) {missing}")
    if len(table) == 0:
        raise ValueError("episode table is empty")
    if "run_id" in table.columns and table["run_id"].nunique(dropna=False) > 1:
        raise ValueError(
            f"episode table holds {table['run_id'].nunique(dropna=False)} runs (column 'run_id'); "
            "these metrics are per run: group by run_id first"
        )
    cols = list(REQUIRED_COLUMNS) + [c for c in ("eval", "eval_mode", *_RUN_COLUMNS) if c in table.columns]
    df = table[cols].copy()

    if "eval" in df.columns:
        bad = ~df["eval"].isin([True, False]) | df["eval"].isna()
        if bad.any():
            raise ValueError(f"column 'eval' must hold booleans, got {df.loc[bad, 'eval'].unique()[:5].tolist()}")
        df["eval"] = df["eval"].astype(bool)
    else:
        df["eval"] = False
    if "eval_mode" in df.columns:
        df["eval_mode"] = df["eval_mode"].fillna("").astype(str)
    else:
        df["eval_mode"] = ""

    for col in _STEP_COLUMNS + ("ret",):
        values = pd.to_numeric(df[col], errors="coerce")
        bad = ~np.isfinite(values.to_numpy(dtype=float))
        if bad.any():
            shown = df.loc[bad, "episode"].tolist()[:5]
            raise ValueError(
                f"column {col!r} has {int(bad.sum())} NaN/infinite/non-numeric value(s) "
                f"(episodes {shown}{'...' if bad.sum() > 5 else ''})"
            )
        if col != "ret" and (values < 0).any():
            raise ValueError(f"column {col!r} must be non-negative, got minimum {values.min()!r}")
        df[col] = values
    if df["phase"].isna().any():
        raise ValueError("column 'phase' has missing values")
    df["phase"] = df["phase"].astype(str)
    # np.lexsort is stable with its last key first: the order of a mergesort by _SORT_KEYS, without pandas'
    # per-key factorising (most of the cost of a metric on a long run)
    order = np.lexsort([df[key].to_numpy() for key in reversed(_SORT_KEYS)])
    df = df.take(order).reset_index(drop=True)
    df.attrs.pop(_PREPARED, None)  # a copy of a prepared frame carries its mark, which names that frame
    return df


def _phase_order(df: pd.DataFrame) -> list[str]:
    """Phases in the order their first training episode ends (evaluation-only phases follow, by step)."""
    train = df[~df["eval"]]
    first = train.groupby("phase", sort=False)["env_step"].min().sort_values(kind="mergesort")
    order = list(first.index)
    rest = df[~df["phase"].isin(order)].groupby("phase", sort=False)["env_step"].min().sort_values(kind="mergesort")
    return order + list(rest.index)


def _source_phase(df: pd.DataFrame, phase: str) -> str | None:
    """The phase just before ``phase``, or None when ``phase`` comes first."""
    order = _phase_order(df)
    i = order.index(phase)
    return order[i - 1] if i > 0 else None


def _has_phase(df: pd.DataFrame, phase: str) -> bool:
    """Whether ``phase`` is in the table. A missing target phase is an error unless the run simply stopped
    before any novelty (only one phase present), which is a legitimate, documented NaN."""
    if not isinstance(phase, str):
        raise ValueError(f"phase must be a string, got {phase!r}")
    present = set(df["phase"].unique())  # not set(column): a Python loop over every episode, 6 ms a call
    if phase in present:
        return True
    if len(present) == 1:
        return False
    raise ValueError(f"phase {phase!r} is not in the table; phases present: {sorted(present)}")


def _select(df: pd.DataFrame, phase: str, episodes: str, eval_mode) -> pd.DataFrame:
    """Rows of the curve asked for: one phase, training or evaluation episodes of one mode."""
    _check_choice("episodes", episodes, ("train", "eval"))
    if episodes == "train":
        return df[(~df["eval"]) & (df["phase"] == phase)]
    ev = df[df["eval"]]
    if ev.empty:
        raise ValueError("episodes='eval' but the table has no evaluation episodes (eval == True)")
    modes = sorted(ev["eval_mode"].unique().tolist())
    if eval_mode is None:
        if len(modes) > 1:
            raise ValueError(f"the table holds evaluation episodes of several eval_mode values {modes}: pass eval_mode=")
    elif eval_mode not in modes:
        raise ValueError(f"eval_mode {eval_mode!r} is not in the table; eval modes present: {modes}")
    else:
        ev = ev[ev["eval_mode"] == eval_mode]
    return ev[ev["phase"] == phase]


def _smooth(ret: pd.Series, window: int, min_periods: int) -> np.ndarray:
    # Trailing window: the value at episode i averages episodes i-window+1..i, never later ones.
    return ret.rolling(window, min_periods=min_periods).mean().to_numpy(dtype=float)


def _asymptote(curve: pd.DataFrame, last_n: int) -> float:
    if len(curve) < last_n:
        return math.nan
    return float(curve["ret"].iloc[-last_n:].mean())


def _injection(df: pd.DataFrame, phase: str, override) -> tuple[float, float]:
    """(injection env_step, cumulative policy updates at injection)."""
    train = df[~df["eval"]]
    if override is not None:
        step = _check_finite_number("injection_step", override)
        before = train[train["env_step"] <= step]
        updates = float(before["policy_updates"].iloc[-1]) if len(before) else 0.0
        return step, updates
    source = _source_phase(df, phase)
    src = train[train["phase"] == source] if source is not None else train.iloc[:0]
    if src.empty:
        raise ValueError(f"no training episodes before phase {phase!r} to place the injection point: pass injection_step=")
    last = src.iloc[-1]  # sorted by env_step: the last source training episode to end
    return float(last["env_step"]), float(last["policy_updates"])


def _first_reach(smoothed: np.ndarray, level: float) -> int | None:
    hit = np.flatnonzero(smoothed >= level)  # NaN (incomplete window) compares False
    return int(hit[0]) if hit.size else None


def _source_level(df: pd.DataFrame, phase: str, source_level: str, last_n: int, window: int, min_periods: int,
                  episodes: str, eval_mode) -> float:
    """The source task's final performance (resilience's P, Tr-AUC's max(r_S)); nan when too short."""
    source = _source_phase(df, phase)
    if source is None:
        raise ValueError(f"phase {phase!r} has no source phase before it")
    curve = _select(df, source, episodes, eval_mode)
    if source_level == "plateau":
        return _asymptote(curve, last_n)
    smoothed = _smooth(curve["ret"].reset_index(drop=True), window, min_periods)
    return math.nan if np.isnan(smoothed).all() else float(np.nanmax(smoothed))


def _no_adapt(df: pd.DataFrame, phase: str, no_adapt: str, eval_mode, max_episodes: int, injection_step,
              min_episodes: int = 1) -> float:
    """Mean return of the pre-novelty policy in the post-novelty env (see no_adaptation_performance)."""
    _, updates_at = _injection(df, phase, injection_step)
    if no_adapt in ("auto", "eval") and df["eval"].any():
        ev = _select(df, phase, "eval", eval_mode)
        if len(ev):
            batch = ev[ev["env_step"] == ev["env_step"].iloc[0]]
            # an evaluation run after a post-novelty update measures an adapted policy, not the old one. The
            # recorder's evaluation at the injection runs at the first step of the new phase, before any
            # episode of it has ended: updates counted there beyond the last source episode's (an agent that
            # updates every few steps, e.g. A2C at a rollout boundary on the injection step) were made on
            # source data, so it still measures the old policy.
            post_train = _select(df, phase, "train", None)
            at_injection = not (post_train["env_step"] < batch["env_step"].iloc[0]).any()
            if at_injection or (batch["policy_updates"] <= updates_at).all():
                return float(batch["ret"].mean())
    if no_adapt == "eval":
        return math.nan
    post = _select(df, phase, "train", None)
    frozen = post[post["policy_updates"] <= updates_at].iloc[:max_episodes]
    return float(frozen["ret"].mean()) if len(frozen) >= min_episodes else math.nan


def _resolve_no_adapt(no_adapt, episodes: str) -> str:
    # By default the old solution is measured on the same kind of episodes as the curve it is compared with.
    if no_adapt is None:
        return _check_choice("episodes", episodes, ("train", "eval"))
    return _check_choice("no_adapt", no_adapt, _NO_ADAPT)


# --------------------------------------------------------------------------------------------------------------
# public metrics


def injection_step(table: pd.DataFrame, phase: str = "post") -> float:
    """The env_step at which the novelty of ``phase`` took effect.

    Defined as the ``env_step`` (cumulative environment steps at episode end) of the last **training** episode
    of the phase before ``phase`` -- ``pre`` for ``post`` -- which is the step at which the first ``phase``
    episode began. Evaluation episodes never move it (they don't count toward env_step). Raises
    ``ValueError`` when the table has no ``phase`` episodes or no training episodes before them.
    """
    df = _prepare(table)
    if not _has_phase(df, phase):
        raise ValueError(f"phase {phase!r} is not in the table (the run has no post-novelty episodes)")
    return _injection(df, phase, None)[0]


def within_post_steps(table: pd.DataFrame, post_steps: int, *, injection_step: float) -> pd.DataFrame:
    """``table`` as it would read had the run stopped ``post_steps`` env steps after ``injection_step``: its rows
    at or before ``injection_step + post_steps`` (the training episodes that had ended by then, the evaluations
    played by then). Agents whose post-novelty budgets differ are compared over the horizon both ran: every
    metric of the shortened table reads as the shorter run's does (its asymptote the last episodes before the
    horizon; an adaptation after it not reached). Raises ``ValueError`` for a bad ``post_steps`` or
    ``injection_step``, or a horizon that leaves no post-novelty episode."""
    post_steps = _check_int("post_steps", post_steps)
    injection_step = _check_finite_number("injection_step", injection_step)
    if "env_step" not in getattr(table, "columns", ()):
        raise ValueError("within_post_steps needs a run table with an env_step column")
    kept = table[table["env_step"] <= injection_step + post_steps]
    if not (kept["env_step"] > injection_step).any():
        raise ValueError(f"no episode of the run ends within {post_steps:,} env steps after the injection at "
                         f"{injection_step:,.0f}: nothing after the novelty to read")
    return kept


def smoothed_returns(
    table: pd.DataFrame,
    phase: str = "post",
    *,
    window: int = 10,
    min_periods: int | None = None,
    episodes: str = "train",
    eval_mode: str | None = None,
) -> pd.DataFrame:
    """The curve the efficiency metrics read: columns ``env_step, policy_updates, ret, smoothed`` of one phase,
    ``smoothed`` being the trailing ``window``-episode mean of ``ret`` within the phase (NaN until
    ``min_periods`` episodes, default ``window``). Useful for plotting exactly what the metrics saw."""
    mp = _min_periods(window, min_periods)
    df = _prepare(table)
    if not _has_phase(df, phase):
        return pd.DataFrame(columns=["env_step", "policy_updates", "ret", "smoothed"])
    curve = _select(df, phase, episodes, eval_mode)[["env_step", "policy_updates", "ret"]].reset_index(drop=True)
    curve["smoothed"] = _smooth(curve["ret"], window, mp)
    return curve


def asymptotic_performance(
    table: pd.DataFrame,
    *,
    phase: str = "post",
    last_n: int = 10,
    baseline: float = 0.0,
    episodes: str = "train",
    eval_mode: str | None = None,
) -> float:
    """Mean raw return of the last ``last_n`` episodes of ``phase``, minus ``baseline``.

    ``baseline`` is the score of a random policy when asymptotic performance is to be reported "relative to a
    random baseline" (chapter 6); the default 0 gives the plain asymptote (chapter 6's table reports raw
    returns, ~0.97). ``nan`` when the phase has fewer than ``last_n`` episodes (including none: a run stopped
    before the novelty). The original code read the last value of SB3's 100-episode ``ep_rew_mean`` instead.
    """
    last_n = _check_int("last_n", last_n)
    baseline = _check_finite_number("baseline", baseline)
    df = _prepare(table)
    if not _has_phase(df, phase):
        return math.nan
    return _asymptote(_select(df, phase, episodes, eval_mode), last_n) - baseline


def _reach(
    table, phase, threshold, window, min_periods, last_n, baseline, target, episodes, eval_mode
) -> tuple[pd.DataFrame, pd.DataFrame | None, int | None, float]:
    """Shared core of the efficiency metrics: (prepared table, phase curve, first-reach index or None, level)."""
    threshold = _check_fraction("threshold", threshold)
    mp = _min_periods(window, min_periods)
    last_n = _check_int("last_n", last_n)
    baseline = _check_finite_number("baseline", baseline)
    if target is not None:
        target = _check_finite_number("target", target)
    df = _prepare(table)
    if not _has_phase(df, phase):
        return df, None, None, math.nan
    curve = _select(df, phase, episodes, eval_mode)
    if curve.empty:
        return df, None, None, math.nan
    if target is None:
        asym = _asymptote(curve, last_n)
        # A fraction of an asymptote at or below the baseline is no recovery at all (a curve of zeros would
        # "reach" 95% of 0 at once): undefined, not zero.
        if math.isnan(asym) or asym <= baseline:
            return df, curve, None, math.nan
        level = baseline + threshold * (asym - baseline)
    else:
        level = target
    smoothed = _smooth(curve["ret"].reset_index(drop=True), window, mp)
    return df, curve, _first_reach(smoothed, level), level


def _adapted_reach(table, phase, threshold, window, min_periods, last_n, baseline, target, episodes, eval_mode,
                   injection_step, old_solution, no_adapt, max_episodes):
    """_reach for the post-novelty efficiencies, with the old-solution rule applied: the index is None when
    ``old_solution="undefined"`` and the pre-novelty policy already met the level (nothing to adapt)."""
    _check_choice("old_solution", old_solution, _OLD_SOLUTION)
    no_adapt = _resolve_no_adapt(no_adapt, episodes)
    max_episodes = _check_int("max_episodes", max_episodes)
    df, curve, i, level = _reach(table, phase, threshold, window, min_periods, last_n, baseline, target, episodes,
                                 eval_mode)
    if i is not None and old_solution == "undefined":
        # A full max_episodes (by default the smoothing window) of old-policy episodes: the old policy's own
        # smoothed value, not one lucky episode of a run that updated right after it.
        q = _no_adapt(df, phase, no_adapt, eval_mode, max_episodes, injection_step, max_episodes)
        # q is nan when too few episodes of the old policy were logged in the new env: the rule cannot apply,
        # and the efficiency is measured as usual.
        if not math.isnan(q) and q >= level:
            return df, curve, None
    return df, curve, i


def adaptive_efficiency(
    table: pd.DataFrame,
    *,
    phase: str = "post",
    threshold: float = 0.95,
    window: int = 10,
    min_periods: int | None = None,
    last_n: int = 10,
    baseline: float = 0.0,
    target: float | None = None,
    episodes: str = "train",
    eval_mode: str | None = None,
    injection_step: float | None = None,
    old_solution: str = "undefined",
    no_adapt: str | None = None,
    max_episodes: int = 10,
) -> float:
    """Environment steps from injection until the smoothed post-novelty curve first reaches its target.

    ``env_step`` at the end of the first ``phase`` episode whose trailing ``window``-episode mean return is
    ``>= baseline + threshold * (A - baseline)``, minus :func:`injection_step`; ``A`` is
    :func:`asymptotic_performance` of the phase (``last_n`` episodes, without baseline). With the defaults this
    is chapter 6's "adaptive efficiency @0.95 with a 10-step moving average". ``target=`` replaces the level by
    an absolute return (e.g. 95% of the optimum, chapter 4's "95% of maximum performance"). Lower is better.

    ``nan`` when: the run has no ``phase`` episodes; the phase is shorter than ``last_n`` episodes (with no
    ``target``); ``A <= baseline`` (nothing recovered, so no fraction of it is meaningful); or the smoothed
    curve never reaches the level (the run never recovers); and, with ``old_solution="undefined"`` (default),
    when the **old solution already meets the level**: :func:`no_adaptation_performance` (the pre-novelty
    policy's mean return in the new env before any post-novelty update, read with ``no_adapt`` -- by default from
    the same kind of episodes as the curve, ``episodes`` -- over its first ``max_episodes`` training episodes,
    which must all have been played before the first update, or over the evaluation batch at the injection) is
    ``>=`` the level. There was nothing to adapt: the curve "reaches" the level as soon as its first window fills
    (e.g. ~10 episodes on LavaProof, whose old path still scores 0.97), which times the logging, not
    adaptation; report :func:`shortcut_discovery` there instead. Where fewer old-policy episodes were logged (an
    agent updating within its first post-novelty episodes, with no evaluation at the injection) the rule cannot
    apply and the efficiency is measured. ``old_solution="measure"`` always measures (the older behaviour). The
    original code smoothed with SB3's 100-episode mean that ran across the injection point, and in places with
    centred windows that look ahead.
    """
    df, curve, i = _adapted_reach(table, phase, threshold, window, min_periods, last_n, baseline, target, episodes,
                                  eval_mode, injection_step, old_solution, no_adapt, max_episodes)
    if i is None:
        return math.nan
    start, _ = _injection(df, phase, injection_step)
    return float(curve["env_step"].iloc[i]) - start


def update_efficiency(
    table: pd.DataFrame,
    *,
    phase: str = "post",
    threshold: float = 0.95,
    window: int = 10,
    min_periods: int | None = None,
    last_n: int = 10,
    baseline: float = 0.0,
    target: float | None = None,
    episodes: str = "train",
    eval_mode: str | None = None,
    injection_step: float | None = None,
    old_solution: str = "undefined",
    no_adapt: str | None = None,
    max_episodes: int = 10,
) -> float:
    """Policy updates after injection to reach asymptotic performance (chapter 6's "update efficiency").

    The cumulative ``policy_updates`` of the episode at which :func:`adaptive_efficiency` stops (same
    definition and keywords), minus ``policy_updates`` at the injection point (that of the last source training
    episode, or of the last training episode ending at or before an explicit ``injection_step``). ``nan`` in
    the same cases as :func:`adaptive_efficiency`, including where the old solution already meets the level
    (``old_solution="undefined"``, default: 0 updates would otherwise read as instant adaptation). Counts
    whatever the agent logs as a policy update (gradient steps, including those on imagined data for
    world-model agents).
    """
    df, curve, i = _adapted_reach(table, phase, threshold, window, min_periods, last_n, baseline, target, episodes,
                                  eval_mode, injection_step, old_solution, no_adapt, max_episodes)
    if i is None:
        return math.nan
    _, updates = _injection(df, phase, injection_step)
    return float(curve["policy_updates"].iloc[i]) - updates


def convergence_efficiency(
    table: pd.DataFrame,
    *,
    phase: str = "pre",
    threshold: float = 0.95,
    window: int = 10,
    min_periods: int | None = None,
    last_n: int = 10,
    baseline: float = 0.0,
    target: float | None = None,
    episodes: str = "train",
    eval_mode: str | None = None,
    start_step: float | None = None,
) -> float:
    """Environment steps from the run start until the smoothed source-task curve first reaches its target.

    The same construction as :func:`adaptive_efficiency`, on ``phase`` (default ``"pre"``) and measured from
    ``start_step``: by default the start of the first training episode, ``env_step - length`` of the
    earliest-ending training episode (exact for one environment; pass ``start_step=0`` for vector envs, whose
    ``env_step`` counts the steps of all sub-environments). ``nan`` when the phase is shorter than ``last_n``
    episodes, its asymptote is ``<= baseline``, or the curve never reaches the level.
    """
    df, curve, i, _ = _reach(table, phase, threshold, window, min_periods, last_n, baseline, target, episodes,
                             eval_mode)
    if i is None:
        return math.nan
    if start_step is None:
        train = df[~df["eval"]]
        first = train.iloc[0]
        start = float(first["env_step"] - first["length"])
    else:
        start = _check_finite_number("start_step", start_step)
    return float(curve["env_step"].iloc[i]) - start


def one_shot_performance(
    table: pd.DataFrame,
    *,
    phase: str = "post",
    after_episodes: int = 1,
    episodes: str = "train",
    eval_mode: str | None = None,
) -> float:
    """Performance post-novelty after only ``after_episodes`` (default 1) episode(s) of interaction.

    ``episodes="train"``: the return of the training episode that follows the first ``after_episodes``
    post-novelty training episodes (the second post episode by default). ``episodes="eval"``: the mean return
    of the first evaluation batch (all ``phase`` evaluation episodes at the smallest ``env_step``) run at or
    after the end of the ``after_episodes``-th post-novelty training episode. ``nan`` when the run has no
    ``phase`` episodes or not enough of them. For agents that update every few thousand steps (PPO) this is
    close to the performance without adaptation; it measures adaptation within one episode.
    """
    after_episodes = _check_int("after_episodes", after_episodes)
    _check_choice("episodes", episodes, ("train", "eval"))
    df = _prepare(table)
    if not _has_phase(df, phase):
        return math.nan
    train = _select(df, phase, "train", None)
    if episodes == "train":
        return float(train["ret"].iloc[after_episodes]) if len(train) > after_episodes else math.nan
    if len(train) < after_episodes:
        return math.nan
    ev = _select(df, phase, "eval", eval_mode)
    ev = ev[ev["env_step"] >= train["env_step"].iloc[after_episodes - 1]]
    if ev.empty:
        return math.nan
    return float(ev.loc[ev["env_step"] == ev["env_step"].iloc[0], "ret"].mean())


def no_adaptation_performance(
    table: pd.DataFrame,
    *,
    phase: str = "post",
    no_adapt: str = "auto",
    eval_mode: str | None = None,
    max_episodes: int = 10,
    injection_step: float | None = None,
    min_episodes: int = 1,
) -> float:
    """The old solution's return in the new environment: the mean return of the *pre-novelty policy* in the
    ``phase`` environment, before any post-novelty policy update.

    * ``no_adapt="eval"``: the mean return of the first ``phase`` evaluation batch (evaluation episodes at the
      smallest post-phase ``env_step``, of ``eval_mode``), provided it ran before any post-novelty update
      (its ``policy_updates`` no larger than at the injection point);
    * ``no_adapt="train"``: the mean return of the first post-novelty training episodes that ended before any
      policy update since injection, at most ``max_episodes`` of them and at least ``min_episodes`` (fewer:
      ``nan``);
    * ``no_adapt="auto"`` (default): ``"eval"`` when such an evaluation batch exists, else ``"train"``.

    ``nan`` when the run has no ``phase`` episodes or no such episode was logged (an agent that updates inside
    its first post-novelty episode, without an evaluation at the injection): no episode of the old policy in
    the new env exists to read. Unlike :func:`resilience`'s ``Q`` it never falls back to an episode played
    while the policy was already changing. Shortcut discovery compares with :func:`old_path_return`, the best
    reading of the old policy, not with this one.
    """
    _check_choice("no_adapt", no_adapt, _NO_ADAPT)
    max_episodes = _check_int("max_episodes", max_episodes)
    min_episodes = _check_int("min_episodes", min_episodes)
    if min_episodes > max_episodes:
        raise ValueError(f"min_episodes must be <= max_episodes ({max_episodes}), got {min_episodes!r}")
    df = _prepare(table)
    if not _has_phase(df, phase):
        return math.nan
    return _no_adapt(df, phase, no_adapt, eval_mode, max_episodes, injection_step, min_episodes)


def resilience(
    table: pd.DataFrame,
    *,
    phase: str = "post",
    window: int = 10,
    min_periods: int | None = None,
    episodes: str = "train",
    eval_mode: str | None = None,
    no_adapt: str = "auto",
    max_episodes: int = 10,
    injection_step: float | None = None,
    source_level: str = "plateau",
    last_n: int = 10,
) -> float:
    """Pre-novelty performance minus post-novelty performance without adaptation (chapter 3).

    ``P - Q`` where

    * ``P`` is the source task's final performance, read by ``source_level``:

      - ``"plateau"`` (default): the source **plateau**, the mean raw return of the last ``last_n`` episodes of
        the source phase (its asymptote, :func:`asymptotic_performance` of that phase);
      - ``"max_smoothed"``: the maximum of the smoothed source-phase curve (trailing ``window`` mean of the
        ``episodes`` curve; with ``window=1`` the best single episode). This is the older reading; it sits above
        the plateau by the noise of a ``window``-episode mean (a stochastic policy's best 10 episodes), so it
        overstates the drop.

    * ``Q`` is the performance of the *pre-novelty policy in the post-novelty environment*:
      :func:`no_adaptation_performance` with the same ``no_adapt`` / ``eval_mode`` / ``max_episodes``, except
      that where it is ``nan`` and ``no_adapt`` is ``"train"`` or ``"auto"`` the first post-novelty training
      episode alone is used (agents updating every step have no frozen episode: the closest available
      measure).

    So it is the size of the drop the novelty causes: **lower is better**, 0 is no drop, negative means the
    novelty helped (a shortcut). ``nan`` when the run has no ``phase`` episodes or the source phase is shorter
    than ``last_n`` episodes (``"plateau"``) or ``min_periods`` (``"max_smoothed"``).
    """
    mp = _min_periods(window, min_periods)
    last_n = _check_int("last_n", last_n)
    max_episodes = _check_int("max_episodes", max_episodes)
    _check_choice("no_adapt", no_adapt, _NO_ADAPT)
    _check_choice("source_level", source_level, SOURCE_LEVELS)
    df = _prepare(table)
    if not _has_phase(df, phase):
        return math.nan
    p = _source_level(df, phase, source_level, last_n, window, mp, episodes, eval_mode)
    if math.isnan(p):
        return math.nan
    q = _no_adapt(df, phase, no_adapt, eval_mode, max_episodes, injection_step)
    if math.isnan(q) and no_adapt in ("auto", "train"):
        post = _select(df, phase, "train", None)
        if post.empty:
            return math.nan
        q = float(post["ret"].iloc[0])
    return p - q


def _target_term(df: pd.DataFrame, phase: str, weighting: str, window: int, episodes: str, eval_mode,
                 injection_step) -> float:
    """Tr-AUC's target term T, read by ``weighting`` (definitions in :func:`transfer_auc`)."""
    target = _select(df, phase, episodes, eval_mode)
    if target.empty:
        return math.nan
    if weighting == "episodes":
        return float(target["ret"].mean())
    if weighting == "curve" and episodes == "train":
        # The curve the thesis plots: a mean return of recent episodes (SB3's ep_rew_mean, defined from the
        # first episode on, over up to its window) against env steps; here it restarts at the injection. Each
        # episode end's value holds until the next episode ends, so the last one spans no steps, and of several
        # episodes ending at one step only the last one's value is drawn there.
        steps = target["env_step"].to_numpy(dtype=float)
        curve = _smooth(target["ret"].reset_index(drop=True), window, 1)
        span = steps[-1] - steps[0]
        if span <= 0:  # one target episode, or all ending at one step: the curve is a single point
            return float(curve[-1])
        return float((curve[:-1] * np.diff(steps)).sum() / span)
    if episodes == "train":
        # Each step of the target phase carries the return of the episode it belongs to: the area under the
        # raw returns drawn against env steps, divided by the steps they span.
        weights = target["length"].to_numpy(dtype=float)
        values = target["ret"].to_numpy(dtype=float)
    else:
        # The evaluation curve, batch means at their training env_step, is already a curve of means, so "curve"
        # and "steps" integrate it alike: a batch stands for the training steps since the previous batch (the
        # first: since the injection), as a training episode stands for the steps it lasted before its end.
        batches = target.groupby("env_step", sort=True)["ret"].mean()
        start, _ = _injection(df, phase, injection_step)
        edges = np.concatenate([[start], batches.index.to_numpy(dtype=float)])
        weights = np.clip(np.diff(edges), 0.0, None)
        values = batches.to_numpy(dtype=float)
    total = weights.sum()
    return float((weights * values).sum() / total) if total > 0 else math.nan


def transfer_auc(
    table: pd.DataFrame,
    *,
    phase: str = "post",
    window: int = 10,
    min_periods: int | None = None,
    episodes: str = "train",
    eval_mode: str | None = None,
    weighting: str = "curve",
    source_level: str = "plateau",
    last_n: int = 10,
    injection_step: float | None = None,
) -> float:
    """Transfer area under the curve, eq. 4.1: ``Tr-AUC = 1/2 * (max(r_S) + 1/K * sum_{i<K} r_{i,T})``.

    ``Tr-AUC = (S + T) / 2`` with

    * ``S``, eq. 4.1's ``max(r_S)``, which the thesis defines as "the final performance on the source task": by
      default (``source_level="plateau"``) the **source plateau**, the mean raw return of the last ``last_n``
      source-phase episodes (the source asymptote, as in :func:`asymptotic_performance`);
      ``source_level="max_smoothed"`` takes the maximum of the trailing ``window``-episode mean of the source
      curve instead (the older reading, above the plateau by the noise of a ``window``-episode mean; it alone
      reads ``min_periods``).
    * ``T``, the target term, read by ``weighting`` from the ``K`` ``phase`` training episodes (returns ``r_i``,
      lengths ``l_i``, ending at env steps ``x_1 <= ... <= x_K``):

      - ``"curve"`` (default; the thesis's, "area under the plotted curve"): the area under the curve the
        thesis's figures plot, the mean return of recent episodes against env steps, divided by the env steps it
        spans. The curve is ``m_i``, the trailing ``window``-episode mean of the target returns, restarting at
        the injection (it never averages in source episodes) and defined from the first target episode on (a
        mean over the ``i`` episodes so far while ``i < window``), drawn as a step function: each episode end's
        value holds until the next episode ends. So ``T = sum_{i<K} m_i * (x_{i+1} - x_i) / (x_K - x_1)``. With
        one target episode, or all ending at one step, the curve is one point and ``T`` is its value
        (``m_K``). It weighs episodes neither equally nor by their length: a long failed episode holds the
        mean of the ``window`` episodes before it, not its own 0, for the steps it lasted.
      - ``"steps"`` (step-weighted): the area under the raw returns drawn against env steps,
        ``T = sum_i r_i * l_i / sum_i l_i``. Each env step of the target phase carries the return of the episode
        it belongs to, so ``T`` is the mean return per env step: a long failed episode weighs as many steps as
        it lasted, rather than as much as a short success (on a MiniGrid task, where failures run to the time
        limit, this is well below the per-episode mean). With vector envs an episode that began before the
        injection and ended after it is a target episode and counts its whole length.
      - ``"episodes"`` (episode-weighted): ``T = 1/K * sum_i r_i``, the mean raw return per target episode (each
        episode weighs the same), the literal ``1/K`` sum of eq. 4.1.

      Only finished episodes count (an episode cut off by the end of the run has no return). With
      ``episodes="eval"`` the target curve is the evaluation curve, batch means at their training ``env_step``,
      already a curve of means: ``"curve"`` and ``"steps"`` then integrate it alike, each batch weighing the
      training steps since the previous batch (the first: since the injection point, :func:`injection_step` or
      ``injection_step=``); ``"episodes"`` is the mean over the evaluation episodes.

    The result is in return units (MiniGrid returns lie in [0, 1]; dm_control's in [0, 1000]); the 1/2 is eq.
    4.1's normalisation and nothing else is normalised. Higher is better. Which weighting a per-run table used
    is in :func:`run_summary`'s ``transfer_auc_weighting`` column (:func:`transfer_auc_label` words it). The
    original code took ``r`` from SB3's 100-episode ``ep_rew_mean`` logged once per rollout, a window running
    across the injection. ``nan`` when the run has no ``phase`` episodes, the source phase is shorter than
    ``last_n`` episodes (``"plateau"``) or ``min_periods`` (``"max_smoothed"``), or, for ``"steps"`` and the
    evaluation curve, the target episodes span no steps.
    """
    mp = _min_periods(window, min_periods)
    last_n = _check_int("last_n", last_n)
    _check_choice("weighting", weighting, tuple(TRANSFER_AUC_WEIGHTINGS))
    _check_choice("source_level", source_level, SOURCE_LEVELS)
    df = _prepare(table)
    if not _has_phase(df, phase):
        return math.nan
    s = _source_level(df, phase, source_level, last_n, window, mp, episodes, eval_mode)
    t = _target_term(df, phase, weighting, window, episodes, eval_mode, injection_step)
    if math.isnan(s) or math.isnan(t):
        return math.nan
    return 0.5 * (s + t)


def transfer_auc_label(weighting="curve") -> str:
    """The words a table heads a Tr-AUC column with: ``"Tr-AUC (area under the plotted curve)"`` (the thesis's
    reading, the default), ``"Tr-AUC (step-weighted)"`` or ``"Tr-AUC (episode-weighted)"``
    (:data:`TRANSFER_AUC_WEIGHTINGS`). ``weighting`` is a weighting name, or a per-run table (e.g. of
    :func:`run_summary` rows) whose ``transfer_auc_weighting`` column is read; a table mixing weightings is a
    ``ValueError``, since its Tr-AUC values are not comparable."""
    if isinstance(weighting, pd.DataFrame):
        if "transfer_auc_weighting" not in weighting.columns:
            raise ValueError("per-run table has no column 'transfer_auc_weighting' (run_summary writes it)")
        found = sorted(set(weighting["transfer_auc_weighting"].dropna()))
        if len(found) != 1:
            raise ValueError(f"per-run table mixes Tr-AUC weightings {found}: its values are not comparable")
        weighting = found[0]
    _check_choice("weighting", weighting, tuple(TRANSFER_AUC_WEIGHTINGS))
    return f"Tr-AUC ({TRANSFER_AUC_WEIGHTINGS[weighting]})"


def old_path_return(
    table: pd.DataFrame,
    *,
    phase: str = "post",
    max_episodes: int = 10,
    injection_step: float | None = None,
) -> float:
    """The old path's return: the best the pre-novelty policy achieves in the ``phase`` environment before any
    post-novelty update. The one definition every reading of shortcut discovery uses.

    * Where the runner evaluated the old policy at the injection (an evaluation batch of ``phase`` played before
      any post-novelty update, as :func:`no_adaptation_performance` with ``no_adapt="eval"`` reads it): the
      **best over its evaluation modes** of the batch's mean return (greedy beside sampled actions). A stochastic
      policy's sampled episodes sit below what the same policy's path gives greedily (LavaProof: 0.956 sampled,
      0.970 greedy), so a run that only sharpens onto the old path after the novelty would otherwise "find a
      shortcut" it never took.
    * Otherwise (no evaluation at the injection): the mean return of the first ``max_episodes`` post-novelty
      training episodes, which must all have ended before any post-novelty update (a full ``max_episodes`` of
      them; fewer: ``nan``).

    ``nan`` when the run has no ``phase`` episodes or neither reading exists. There is deliberately no choice of
    reading: a caller that compared the asymptote with the sampled training episodes where a greedy evaluation
    of the same old policy scored higher would count sharpening as discovery.
    """
    max_episodes = _check_int("max_episodes", max_episodes)
    df = _prepare(table)
    if not _has_phase(df, phase):
        return math.nan
    return _old_path_return(df, phase, max_episodes, injection_step)


def _old_path_return(df: pd.DataFrame, phase: str, max_episodes: int, injection_step) -> float:
    """:func:`old_path_return` on a prepared table that has ``phase``."""
    modes = sorted(set(df.loc[df["eval"] & (df["phase"] == phase), "eval_mode"]))
    readings = [_no_adapt(df, phase, "eval", mode, max_episodes, injection_step, max_episodes) for mode in modes]
    readings = [q for q in readings if not math.isnan(q)]
    if readings:
        return float(max(readings))
    return _no_adapt(df, phase, "train", None, max_episodes, injection_step, max_episodes)


def shortcut_discovery(
    table: pd.DataFrame,
    *,
    phase: str = "post",
    last_n: int = 10,
    window: int = 10,
    min_periods: int | None = None,
    margin: float = 0.01,
    episodes: str = "train",
    eval_mode: str | None = None,
    max_episodes: int = 10,
    injection_step: float | None = None,
) -> dict:
    """Whether a run found a better solution than its old one after the novelty (a shortcut), and when.

    Returns ``{"old_path_return", "target_asymptote", "shortcut_discovered", "steps_to_shortcut"}``:

    * ``old_path_return`` ``Q``: :func:`old_path_return` -- the best the pre-novelty policy achieves in the *new*
      environment before any post-novelty update, from the evaluation at the injection where there is one (best
      over its modes), else from its first ``max_episodes`` frozen training episodes. This, not the source
      asymptote, is "the old solution still works": it measures the old path where the shortcut now exists, so
      it is right whether or not the novelty changed the old path's return too. It takes no ``no_adapt``: no
      caller can compare with a lower reading of the same old policy (sampled training episodes where a greedy
      evaluation scored more), which would count a policy sharpening onto its old path as a discovery.
    * ``target_asymptote`` ``A``: :func:`asymptotic_performance` of ``phase`` (last ``last_n`` episodes of the
      ``episodes`` curve, of ``eval_mode`` for evaluation episodes).
    * ``shortcut_discovered``: ``A > Q + margin * |Q|``, a Python ``bool``; ``None`` where ``Q`` or ``A`` is
      ``nan``. ``margin`` (default 0.01, i.e. 1% of the old return) keeps sampling noise from counting: two
      samples of the same stochastic policy on the old path differ by a fraction of a percent, while a MiniGrid
      shortcut of even a few steps gains more (LavaProof's: 0.970 -> 0.9925, +2.3%).
    * ``steps_to_shortcut``: env steps from the injection point to the end of the first ``phase`` episode whose
      trailing ``window``-episode mean exceeds ``Q + margin * |Q|``; ``nan`` unless the shortcut was
      discovered (a curve that crossed and fell back found nothing it kept), or if the smoothed curve never
      crossed (possible only with ``window > last_n``).

    Read it on runs that converged on the source task (:func:`otta_lib.stats.shortcut_discovery_rate`): a run
    that never learned the old path has ``Q`` near 0 and "discovers" any solution. Meaningful on a shortcut
    novelty, where the old solution still works; on other novelties ``Q`` is the collapsed old return.
    """
    last_n = _check_int("last_n", last_n)
    mp = _min_periods(window, min_periods)
    max_episodes = _check_int("max_episodes", max_episodes)
    margin = _check_finite_number("margin", margin)
    if margin < 0:
        raise ValueError(f"margin must be >= 0, got {margin!r}")
    _check_choice("episodes", episodes, ("train", "eval"))
    out = dict(old_path_return=math.nan, target_asymptote=math.nan, shortcut_discovered=None,
               steps_to_shortcut=math.nan)
    df = _prepare(table)
    if not _has_phase(df, phase):
        return out
    curve = _select(df, phase, episodes, eval_mode)
    q = _old_path_return(df, phase, max_episodes, injection_step)
    a = _asymptote(curve, last_n)
    out.update(old_path_return=q, target_asymptote=a)
    if math.isnan(q) or math.isnan(a):
        return out
    bar = q + margin * abs(q)
    out["shortcut_discovered"] = bool(a > bar)
    if out["shortcut_discovered"]:
        smoothed = _smooth(curve["ret"].reset_index(drop=True), window, mp)
        hit = np.flatnonzero(smoothed > bar)
        if hit.size:
            start, _ = _injection(df, phase, injection_step)
            out["steps_to_shortcut"] = float(curve["env_step"].iloc[int(hit[0])]) - start
    return out


def converged(
    table: pd.DataFrame,
    phase: str = "pre",
    threshold: float = 0.9,
    *,
    reference: float = 1.0,
    last_n: int = 10,
    episodes: str = "train",
    eval_mode: str | None = None,
) -> bool:
    """Whether the run converged on ``phase``: ``asymptotic_performance(phase, last_n) >= threshold * reference``.

    Returns a Python ``bool``. ``reference`` is the performance scale the threshold is a fraction of: the
    default 1.0 is the upper bound of MiniGrid returns, so the default asks for a final mean return of 0.9;
    for dm_control (returns up to 1000) pass ``reference=1000``. ``phase="pre"`` is the source task (the
    thesis's filter, "converged on the source task"), ``phase="post"`` the target. Raises ``ValueError`` when
    the phase has fewer than ``last_n`` episodes (including none), since a run cut short has neither converged
    nor failed to.
    """
    threshold = _check_fraction("threshold", threshold)
    reference = _check_finite_number("reference", reference)
    last_n = _check_int("last_n", last_n)
    df = _prepare(table)
    curve = _select(df, phase, episodes, eval_mode) if _has_phase(df, phase) else df.iloc[:0]
    if len(curve) < last_n:
        raise ValueError(
            f"converged(phase={phase!r}) needs at least last_n={last_n} {episodes} episodes of that phase, "
            f"the run has {len(curve)}"
        )
    return bool(_asymptote(curve, last_n) >= threshold * reference)


def _split_runs(tables) -> list[pd.DataFrame]:
    if isinstance(tables, pd.DataFrame):
        if "run_id" not in tables.columns:
            return [tables]
        return [g for _, g in tables.groupby("run_id", sort=True)]
    if isinstance(tables, Mapping):
        tables = list(tables.values())
    out = list(tables)
    if not all(isinstance(t, pd.DataFrame) for t in out):
        raise TypeError("adaptive_frequency expects episode tables (DataFrames), or one table with a run_id column")
    return out


def adaptive_frequency(
    tables: Iterable[pd.DataFrame] | pd.DataFrame,
    *,
    phase: str = "post",
    source_threshold: float = 0.9,
    target_threshold: float = 0.9,
    reference: float = 1.0,
    last_n: int = 10,
    episodes: str = "train",
    eval_mode: str | None = None,
    old_solution: str = "undefined",
    no_adapt: str | None = None,
    max_episodes: int = 10,
) -> float:
    """Fraction of runs that converged on the target among those that converged on the source (appendix table).

    ``tables``: an iterable (or dict) of per-run episode tables, or one table with a ``run_id`` column. A run
    counts as converged on the source when ``converged(t, "pre", source_threshold, ...)`` and on the target
    when ``converged(t, phase, target_threshold, ...)``; a source-converged run without ``last_n`` target
    episodes is a ``ValueError`` (it cannot be counted either way).

    With ``old_solution="undefined"`` (default) a source-converged run whose old solution already meets the
    target bar -- :func:`no_adaptation_performance` ``>= target_threshold * reference`` (read with ``no_adapt``,
    by default from ``episodes``, over a full ``max_episodes`` training episodes) -- is not counted: it
    "converged on the target" without adapting (a shortcut novelty's old path), so it says nothing about how
    often adaptation succeeds.
    ``old_solution="measure"`` counts it (the older behaviour). ``nan`` when no run is left to count.
    """
    _check_choice("old_solution", old_solution, _OLD_SOLUTION)
    no_adapt = _resolve_no_adapt(no_adapt, episodes)
    max_episodes = _check_int("max_episodes", max_episodes)
    target_threshold = _check_fraction("target_threshold", target_threshold)
    reference = _check_finite_number("reference", reference)
    runs = _split_runs(tables)
    kw = dict(reference=reference, last_n=last_n, episodes=episodes, eval_mode=eval_mode)
    counted = [t for t in runs if converged(t, "pre", source_threshold, **kw)]
    if old_solution == "undefined":
        def old_meets(t):
            q = no_adaptation_performance(t, phase=phase, no_adapt=no_adapt, eval_mode=eval_mode,
                                          max_episodes=max_episodes, min_episodes=max_episodes)
            return not math.isnan(q) and q >= target_threshold * reference
        counted = [t for t in counted if not old_meets(t)]
    if not counted:
        return math.nan
    return float(np.mean([converged(t, phase, target_threshold, **kw) for t in counted]))


def run_summary(
    table: pd.DataFrame,
    *,
    phase: str = "post",
    threshold: float = 0.95,
    window: int = 10,
    last_n: int = 10,
    converge_threshold: float = 0.9,
    reference: float = 1.0,
    episodes: str = "train",
    eval_mode: str | None = None,
    injection_step: float | None = None,
    start_step: float | None = None,
    weighting: str = "curve",
    source_level: str = "plateau",
    old_solution: str = "undefined",
    shortcut_margin: float = 0.01,
    no_adapt: str | None = None,
) -> dict:
    """Every metric of one run as a dict (one row of a per-run table for :mod:`otta_lib.stats`).

    ``injection_step`` / ``start_step`` go to the metrics that take them: pass the run's injection point and 0
    for runs on vector envs, where the table alone can only bound them (see :func:`injection_step`).
    ``weighting`` / ``source_level`` go to :func:`transfer_auc` (and ``source_level`` to :func:`resilience`):
    by default ``"curve"``, the thesis's Tr-AUC, whose target term is the area under the plotted curve (the
    trailing ``window``-episode mean of the target returns against env steps); ``"steps"`` (step-weighted) and
    ``"episodes"`` (episode-weighted) are the named variants;
    ``old_solution`` to the efficiencies, ``shortcut_margin`` to :func:`shortcut_discovery`. ``no_adapt``
    (:func:`no_adaptation_performance`; by default the kind of ``episodes``) is how the old solution is read for
    the efficiencies' rule and ``no_adaptation_performance``: an agent that updates within its first post-novelty
    training episodes (A2C, Dreamer) has no such episodes to read, so compare agents with ``no_adapt="eval"``, the
    evaluation the runner plays at the injection before any post-novelty update. Shortcut discovery takes no
    ``no_adapt``: it always compares with :func:`old_path_return`.

    Identifying columns (``run_id, experiment, env_id, novelty, agent, seed, scale``) present in the table are
    copied; ``converged_source`` / ``converged_target`` are :func:`converged` on ``pre`` / ``phase``, ``None``
    when a phase is too short to tell. Besides the metrics:

    * ``transfer_auc_weighting``: the Tr-AUC weighting used (``"curve"`` / ``"steps"`` / ``"episodes"``), so
      that every table built from these rows can say which (:func:`transfer_auc_label`);
    * ``source_asymptote``: the source plateau (:func:`asymptotic_performance` of ``pre``);
    * ``no_adaptation_performance``: the old solution's return in the new env (read with ``no_adapt``; from
      training episodes, a full 10 played before the first post-novelty update), the number the efficiency rule
      compares with;
    * ``old_path_return``: :func:`old_path_return`, the best the old solution achieves in the new env, the
      number :func:`shortcut_discovery` compares with;
    * ``old_solution_meets_threshold``: whether it is ``>=`` the adaptive-efficiency level (``threshold`` times
      the target asymptote), i.e. why the efficiencies are ``nan`` under ``old_solution="undefined"``;
      ``None`` when either side is undefined;
    * ``old_solution_converged``: whether it is ``>= converge_threshold * reference``, the target-convergence
      bar (a run the adaptive frequency must not count); ``None`` when undefined;
    * ``shortcut_discovered``, ``steps_to_shortcut``: :func:`shortcut_discovery` (its target asymptote is
      ``asymptotic_performance``).
    """
    _check_choice("weighting", weighting, tuple(TRANSFER_AUC_WEIGHTINGS))
    _check_choice("source_level", source_level, SOURCE_LEVELS)
    _check_choice("old_solution", old_solution, _OLD_SOLUTION)
    out = {c: table[c].iloc[0] for c in _RUN_COLUMNS
           if c in table.columns and len(table)}
    table = prepare(table)
    curve = dict(episodes=episodes, eval_mode=eval_mode)
    eff = dict(phase=phase, threshold=threshold, window=window, last_n=last_n, injection_step=injection_step,
               no_adapt=no_adapt, **curve)
    out["resilience"] = resilience(table, phase=phase, window=window, injection_step=injection_step,
                                   source_level=source_level, last_n=last_n, **curve)
    out["one_shot_performance"] = one_shot_performance(table, phase=phase, **curve)
    out["asymptotic_performance"] = asymptotic_performance(table, phase=phase, last_n=last_n, **curve)
    out["adaptive_efficiency"] = adaptive_efficiency(table, old_solution=old_solution, **eff)
    out["update_efficiency"] = update_efficiency(table, old_solution=old_solution, **eff)
    out["convergence_efficiency"] = convergence_efficiency(
        table, threshold=threshold, window=window, last_n=last_n, start_step=start_step, **curve)
    out["transfer_auc"] = transfer_auc(table, phase=phase, window=window, weighting=weighting,
                                       source_level=source_level, last_n=last_n, injection_step=injection_step,
                                       **curve)
    out["transfer_auc_weighting"] = weighting
    # "pre", like converged_source: the source of a single novelty
    out["source_asymptote"] = (asymptotic_performance(table, phase="pre", last_n=last_n, **curve)
                               if "pre" in set(table["phase"].unique()) else math.nan)
    for name, ph in (("converged_source", "pre"), ("converged_target", phase)):
        try:
            out[name] = converged(table, ph, converge_threshold, reference=reference, last_n=last_n, **curve)
        except ValueError as err:
            if "needs at least" not in str(err):
                raise
            out[name] = None
    q = no_adaptation_performance(table, phase=phase, no_adapt=_resolve_no_adapt(no_adapt, episodes),
                                  eval_mode=eval_mode, injection_step=injection_step, max_episodes=10,
                                  min_episodes=10)
    out["no_adaptation_performance"] = q
    a = out["asymptotic_performance"]
    out["old_solution_meets_threshold"] = (None if math.isnan(q) or math.isnan(a) or a <= 0
                                           else bool(q >= threshold * a))
    out["old_solution_converged"] = None if math.isnan(q) else bool(q >= converge_threshold * reference)
    # the old path's return is shortcut discovery's own (metrics.old_path_return), whatever no_adapt says: the
    # best reading of the old policy, not necessarily the number the efficiencies' rule compares with
    found = shortcut_discovery(table, phase=phase, last_n=last_n, window=window, margin=shortcut_margin,
                               injection_step=injection_step, **curve)
    del found["target_asymptote"]  # asymptotic_performance
    out.update(found)
    return out


def curve_on_grid(table: pd.DataFrame, grid, *, injection_step: float, window: int = 50) -> np.ndarray:
    """One run's training return, smoothed with a trailing ``window``-episode mean over both phases, read at
    ``grid`` (env steps relative to ``injection_step``): at each grid point, the value after the last episode
    that ended there or before; NaN before ``window`` episodes have ended. Curves of several runs on one grid
    are what :func:`otta_lib.stats.iqm_curve` aggregates."""
    _check_int("window", window)
    df = _prepare(table)
    df = df[~df["eval"]].sort_values("env_step") if "eval" in df.columns else df.sort_values("env_step")
    smooth = df["ret"].rolling(window, min_periods=window).mean().to_numpy()
    x = df["env_step"].to_numpy(dtype=float) - float(injection_step)
    idx = np.searchsorted(x, np.asarray(grid, dtype=float), side="right") - 1
    return np.where(idx >= window - 1, smooth[np.clip(idx, 0, None)], np.nan)
