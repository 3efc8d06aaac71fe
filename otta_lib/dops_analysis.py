"""Chapter 5's analysis: DOPS against DreamerV3 with uniform replay and with Curious Replay, read from the runs of
the ``dops`` study into plain tables and arrays for notebook 03 (nothing here trains or draws).

* **Per-run metrics** (:func:`per_run_metrics`): :func:`otta_lib.metrics.run_summary` of every run, with the
  reference of each task the best source plateau any run of it reached; convergence efficiency is measured to a
  level common to every run of a task (95% of that plateau), so that a run that plateaus low is never "fast".
* **DOPS against one baseline, task by task** (:func:`improvement_over`, :func:`spread_over`), with Newcombe's
  score interval of P(A > B) (:func:`otta_lib.stats.poi_score_interval`), the interval the verdict rule reads from
  5 runs per side. A task where a side has no run gives a row of NaN with its run counts, so a partial sweep still
  tabulates and says what is missing. :func:`censor_unadapted` and :func:`censor_unreached` rank a run that never
  reached a level below every run that did, so that a failure loses a comparison instead of leaving it.
* **The mechanism's diagnostics** (:mod:`otta_lib.agents.dreamer.diagnostics`): the per-window columns of an
  episode table read on a grid of env steps (:func:`diagnostic_on_grid`) or averaged over the windows before and
  after the injection (:func:`window_summary`), and the manifest's ``replay_visits_by_age`` as a table
  (:func:`visits_by_age`), on a common age grid (:func:`visits_on_grid`) or in a few numbers
  (:func:`visits_summary`).
* **The study itself**: its settings at a scale beside the thesis's (:func:`scale_table`, :func:`run_settings`),
  which runs of the sweep are there (:func:`sweep_coverage`) and the sampling-cost benchmark
  (:func:`read_sampling_cost`); :func:`missing_runs_text` says in words what a partial sweep lacks.

Every function validates what it is given; bad input is a ``ValueError`` naming the value and what is allowed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import pandas as pd

from otta_lib import metrics, stats
from otta_lib.agents.dreamer.diagnostics import REPLAY_DIAGNOSTICS

__all__ = [
    "AGENTS",
    "BASELINES",
    "LABELS",
    "TD_COLUMNS",
    "CONVERGE_THRESHOLD",
    "LEVEL",
    "per_run_metrics",
    "censor_unadapted",
    "censor_unreached",
    "improvement_over",
    "spread_over",
    "phase_curves",
    "diagnostic_on_grid",
    "window_rows",
    "window_summary",
    "visits_by_age",
    "visits_on_grid",
    "visits_summary",
    "read_sampling_cost",
    "scale_table",
    "run_settings",
    "sweep_coverage",
    "missing_runs_text",
]

#: The study's agents (``otta_lib.experiments.presets.DOPS_AGENTS``) in the order every table lists them, and
#: the words a reader sees for each.
LABELS = {"dreamerv3": "DreamerV3 (uniform)", "dreamerv3-cr": "Curious Replay", "dops": "DOPS"}
AGENTS = tuple(LABELS)
BASELINES = ("dreamerv3", "dreamerv3-cr")
#: The |δ| statistics of the actor's and the critic's trajectories (their overlap is ``actor_critic_overlap``).
TD_COLUMNS = tuple(c for c in REPLAY_DIAGNOSTICS if "_td_" in c)
#: A run converged on a phase when its plateau is at least this fraction of the task's best source plateau.
CONVERGE_THRESHOLD = 0.9
#: Convergence efficiency: env steps to this fraction of the task's best source plateau.
LEVEL = 0.95
_BENCH_ROW = ("cpu_s_per_update", "cpu_s_per_update_all", "selector_share_of_update", "ratio_to_uniform")
_VISIT_KEYS = ("env_step", "age_bin_width", "age_lo", "rows", "post_rows", "visits", "evicted_visits",
               "total_visits")


def _check_frame(name: str, frame, *columns) -> None:
    if not isinstance(frame, pd.DataFrame):
        raise ValueError(f"{name} must be a pandas.DataFrame, got {type(frame).__name__}")
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise ValueError(f"{name} has no column(s) {missing}; it has {list(frame.columns)}")


def _check_positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def _is_bool(v) -> bool:
    return isinstance(v, (bool, np.bool_))


# --------------------------------------------------------------------------------------------------- per run
def per_run_metrics(tables: Mapping[str, pd.DataFrame], specs: Mapping[str, object], *, last_n: int) -> pd.DataFrame:
    """One row per run: :func:`otta_lib.metrics.run_summary` and the settings it was read with.

    ``tables``: run id -> that run's episode table; ``specs``: run id -> its :class:`~otta_lib.experiments.spec.RunSpec`
    (every table needs one). ``last_n``: the episodes a plateau is the mean of (the notebook's ``LAST_N``).

    Read as chapter 6's notebook reads a Dreamer: the old solution from the stochastic evaluation at the injection
    (``no_adapt="eval"``: Dreamer updates every few env steps, so it plays no frozen post-novelty training
    episode), the injection at the spec's ``pre_steps``, steps counted from 0 over all sub-envs. Per task:

    * ``source_best``: the best source plateau (mean of the last ``last_n`` source episodes) of any run of it;
    * ``converged_source`` / ``converged_target``: plateau at least :data:`CONVERGE_THRESHOLD` of ``source_best``
      (``None`` where the phase has fewer than ``last_n`` training episodes). Where ``source_best`` is not above 0
      no run learned anything, and no run counts as converged (a bar of 0.9 x 0 would pass every run);
    * ``convergence_efficiency``: env steps from the start until the source curve (trailing 10-episode mean)
      first reaches :data:`LEVEL` of ``source_best`` -- a level common to the task, as chapter 4's Table A.1
      reads it, not the run's own plateau; ``nan`` when it never does, or where ``source_best`` is not above 0;
    * ``transfer_auc``: eq. 4.1 with its default weighting (the area under the plotted curve) and ``last_n``;
      ``adaptive_efficiency``: env steps from the injection to 95% of the run's own post-novelty plateau, ``nan``
      where the old solution already meets it (:func:`otta_lib.metrics.adaptive_efficiency`).

    Also ``pre_steps``, ``post_steps`` and ``is_control``. Rows are sorted by task, agent (:data:`AGENTS` order)
    and seed.
    """
    last_n = _check_positive_int("last_n", last_n)
    if not isinstance(tables, Mapping) or not isinstance(specs, Mapping):
        raise ValueError("tables and specs must be mappings of run id -> episode table / RunSpec")
    missing = sorted(set(tables) - set(specs))
    if missing:
        raise ValueError(f"no spec for run(s) {missing}: every table needs the RunSpec it was trained from")
    if not tables:
        raise ValueError("tables is empty: give at least one run")
    prepared = {rid: metrics.prepare(t) for rid, t in tables.items()}
    plateau = {rid: metrics.asymptotic_performance(t, phase="pre", last_n=last_n) for rid, t in prepared.items()}
    best: dict[str, float] = {}
    for rid, value in plateau.items():
        task = specs[rid].novelty
        if np.isfinite(value):
            best[task] = max(best.get(task, -math.inf), float(value))
    rows = []
    for rid, t in prepared.items():
        s = specs[rid]
        source_best = best.get(s.novelty, math.nan)
        learned = bool(np.isfinite(source_best) and source_best > 0)
        # where nothing was learnt any finite reference will do: the convergence it decides is overwritten below
        row = metrics.run_summary(t, last_n=last_n, eval_mode="stochastic", reference=source_best if learned else 1.0,
                                  converge_threshold=CONVERGE_THRESHOLD, injection_step=s.pre_steps, start_step=0,
                                  no_adapt="eval")
        if not learned:  # no run of the task learned anything: nothing converged, whatever the bar reads
            row["converged_source"] = False if row["converged_source"] is not None else None
            row["converged_target"] = False if row["converged_target"] is not None else None
        row["convergence_efficiency"] = (metrics.convergence_efficiency(t, target=LEVEL * source_best, start_step=0,
                                                                        last_n=last_n) if learned else math.nan)
        row.update(run_id=rid, novelty=s.novelty, agent=s.agent, seed=s.seed, source_best=source_best,
                   pre_steps=s.pre_steps, post_steps=s.post_steps, is_control=bool(s.is_control))
        rows.append(row)
    out = pd.DataFrame(rows)
    order = {a: i for i, a in enumerate(AGENTS)}
    return (out.assign(_agent=out["agent"].map(lambda a: order.get(a, len(order))))
            .sort_values(["novelty", "_agent", "agent", "seed"], kind="stable").drop(columns="_agent")
            .reset_index(drop=True))


def censor_unadapted(per_run: pd.DataFrame, value: str = "adaptive_efficiency") -> pd.DataFrame:
    """:func:`otta_lib.stats.censor_unadapted` over the runs whose target convergence is known: a run that
    converged on the first task and never on the second gets a ``value`` worse than every run of its task that
    re-converged. A run whose post-novelty phase is too short to tell (``converged_target`` ``None``) keeps its
    ``nan`` and so drops out of a comparison rather than being counted as a failure. Returns a copy."""
    _check_frame("per_run", per_run, value, "novelty", "converged_source", "converged_target")
    known = per_run["converged_target"].map(_is_bool).to_numpy(dtype=bool)
    out = per_run.copy()
    out[value] = out[value].astype(float)
    if known.any():
        out.loc[known, value] = stats.censor_unadapted(per_run[known], value)[value].to_numpy()
    return out


def censor_unreached(per_run: pd.DataFrame, value: str = "convergence_efficiency", *, task: str = "novelty"
                     ) -> pd.DataFrame:
    """A copy of ``per_run`` in which every ``nan`` of the lower-is-better ``value`` (a run that never reached the
    level) is worse than every finite value of its task: the task's largest plus 1 (1 where none is finite).

    For comparisons over *all* runs, such as tabula-rasa learning, where a run that never learned the source is
    the slowest learner of all and dropping it would hide exactly that. Only ranks matter to P(A > B), so the
    censored value is a rank, not a step count: never aggregate it."""
    if value not in stats.HIGHER_IS_BETTER or stats.HIGHER_IS_BETTER[value]:
        allowed = sorted(k for k, up in stats.HIGHER_IS_BETTER.items() if not up)
        raise ValueError(f"censor_unreached censors a lower-is-better metric; got {value!r}, allowed: {allowed}")
    _check_frame("per_run", per_run, value, task)
    out = per_run.copy()
    out[value] = out[value].astype(float)
    worst = (out.groupby(task, sort=False)[value].transform("max") + 1.0).fillna(1.0)
    out[value] = out[value].fillna(worst)
    return out


def _comparison_rows(per_run, value, baseline, agent, on, tasks, compare) -> pd.DataFrame:
    """One row per task of ``compare(x, y)`` over the two sides' runs after the convergence filter ``on`` (NaN
    values left out); a side with no run there gives NaN bounds and estimate."""
    _check_frame("per_run", per_run, value, "novelty", "agent")
    for name, who in (("agent", agent), ("baseline", baseline)):
        if not isinstance(who, str) or not who:
            raise ValueError(f"{name} must be an agent name, got {who!r}")
    if agent == baseline:
        raise ValueError(f"agent and baseline are both {agent!r}: compare two different agents")
    label = stats.conditioning_label(on)
    kept = stats.converged_runs(per_run, on=on) if on is not None else per_run
    tasks = list(dict.fromkeys(per_run["novelty"])) if tasks is None else list(tasks)
    rows = []
    for task in tasks:
        def scores(a, table):
            v = table.loc[(table["novelty"] == task) & (table["agent"] == a), value].to_numpy(dtype=float)
            return v[~np.isnan(v)]
        x, y = scores(agent, kept), scores(baseline, kept)
        found = compare(x, y) if len(x) and len(y) else dict(estimate=math.nan, ci_low=math.nan, ci_high=math.nan)
        rows.append({"novelty": task, "algorithm": agent, "baseline": baseline, "metric": value,
                     **found, "n_x": len(x), "n_y": len(y),
                     "runs_x": int(((per_run["novelty"] == task) & (per_run["agent"] == agent)).sum()),
                     "runs_y": int(((per_run["novelty"] == task) & (per_run["agent"] == baseline)).sum()),
                     "conditioned_on": label, "interval": "poi_score"})
    columns = ["novelty", "algorithm", "baseline", "metric", "estimate", "ci_low", "ci_high", "n_x", "n_y", "runs_x",
               "runs_y", "conditioned_on", "interval"]
    return pd.DataFrame(rows, columns=columns + [c for c in (rows[0] if rows else {}) if c not in columns])


def _score(p: dict) -> dict:
    """The estimate and bounds of a :func:`otta_lib.stats.poi_score_interval` result (its counts are the caller's)."""
    return {k: p[k] for k in ("estimate", "ci_low", "ci_high")}


def improvement_over(per_run: pd.DataFrame, value: str, baseline: str, *, agent: str = "dops", on="source",
                     tasks: Sequence[str] | None = None) -> pd.DataFrame:
    """P(``agent`` > ``baseline``) on ``value``, task by task, with Newcombe's score interval.

    ``on``: the convergence filter applied to both sides first (``"source"``, ``("source", "target")`` or
    ``None`` for all runs); runs whose ``value`` is ``nan`` are then left out (censor failures first with
    :func:`censor_unadapted` / :func:`censor_unreached` to count them). Lower is better where
    :data:`otta_lib.stats.HIGHER_IS_BETTER` says so (the scores are negated), so an estimate above 0.5 always
    means ``agent`` is better; an unknown metric is a ``ValueError``. ``tasks``: the tasks to report, in order
    (default: those of ``per_run``), a task without runs of a side giving a NaN row.

    Returns columns ``novelty, algorithm, baseline, metric, estimate, ci_low, ci_high, n_x, n_y`` (runs compared),
    ``runs_x, runs_y`` (runs before the filter), ``conditioned_on`` and ``interval`` (``"poi_score"``, which
    :meth:`otta_lib.verdicts.Claim.check` reads).
    """
    if value not in stats.HIGHER_IS_BETTER:
        raise ValueError(f"direction of {value!r} unknown; allowed: {sorted(stats.HIGHER_IS_BETTER)}")
    sign = 1.0 if stats.HIGHER_IS_BETTER[value] else -1.0
    return _comparison_rows(per_run, value, baseline, agent, on, tasks,
                            lambda x, y: _score(stats.poi_score_interval(sign * x, sign * y)))


def spread_over(per_run: pd.DataFrame, value: str, baseline: str, *, agent: str = "dops", on="source",
                tasks: Sequence[str] | None = None) -> pd.DataFrame:
    """Whether ``agent``'s runs spread less on ``value`` than ``baseline``'s (the thesis's "tighter confidence
    intervals"), task by task: P(|x - median(x)| < |y - median(y)|), a run of ``agent`` against a run of
    ``baseline``, with Newcombe's score interval (:func:`otta_lib.stats.poi_score_interval` of the negated
    absolute deviations). Above 0.5: ``agent``'s runs lie closer to their median than ``baseline``'s do to theirs.

    This is Brown and Forsythe's (1974) test of equal spread -- compare the absolute deviations from each group's
    median -- with the rank comparison P(A > B) in place of their analysis of variance, so that it holds without
    normal scores. The deviations from a sample's own median are not independent draws (one of an odd sample is 0),
    which :mod:`otta_lib.coverage`'s simulation of the score interval does not model: read its minimum n as a floor.

    ``on``, ``tasks`` and the columns returned are :func:`improvement_over`'s, plus ``spread_x`` / ``spread_y``,
    each side's median absolute deviation (in ``value``'s unit).
    """
    _check_frame("per_run", per_run, value)

    def compare(x, y):
        dx, dy = np.abs(x - np.median(x)), np.abs(y - np.median(y))
        return {**_score(stats.poi_score_interval(-dx, -dy)), "spread_x": float(np.median(dx)),
                "spread_y": float(np.median(dy))}

    out = _comparison_rows(per_run, value, baseline, agent, on, tasks, compare)
    for column in ("spread_x", "spread_y"):
        if column not in out.columns:  # no task had runs on both sides
            out[column] = math.nan
    return out


# --------------------------------------------------------------------------------------------------- curves
def phase_curves(tables: Sequence[pd.DataFrame], grid, *, phase: str, starts: Sequence[float], window: int
                 ) -> np.ndarray:
    """Each run's training return in ``phase`` alone, smoothed with a trailing ``window``-episode mean that starts
    at the phase's first episode (never averaging in the other phase's, as the metrics' curves do), read at
    ``grid``: env steps since ``starts[i]`` (0 for the source phase, the injection step for the target phase).
    At each grid point the value after the last episode that ended there or before; NaN before ``window``
    episodes of the phase have ended, or where the run has no such episode. Returns ``(runs, points)`` for
    :func:`otta_lib.stats.iqm_curve` (drop the columns with a NaN first)."""
    if phase not in ("pre", "post"):
        raise ValueError(f"phase must be 'pre' (the source task) or 'post' (the target task), got {phase!r}")
    window = _check_positive_int("window", window)
    tables, starts = list(tables), list(starts)
    if len(tables) != len(starts):
        raise ValueError(f"one start per table: got {len(tables)} tables and {len(starts)} starts")
    grid = np.asarray(grid, dtype=float)
    out = np.full((len(tables), grid.size), np.nan)
    for i, (table, start) in enumerate(zip(tables, starts)):
        _check_frame("table", table, "phase", "env_step", "ret")
        rows = table[table["phase"] == phase]
        if "eval" in rows.columns:
            rows = rows[~rows["eval"].astype(bool)]
        if len(rows):
            out[i] = metrics.curve_on_grid(rows, grid, injection_step=float(start), window=window)
    return out


def _training_rows(table: pd.DataFrame) -> pd.DataFrame:
    rows = table[~table["eval"].astype(bool)] if "eval" in table.columns else table
    return rows.sort_values(["env_step", "episode"] if "episode" in rows.columns else ["env_step"], kind="stable")


def diagnostic_on_grid(table: pd.DataFrame, column: str, grid, *, injection_step: float) -> np.ndarray:
    """One run's diagnostic ``column`` (e.g. ``replay_post_share``) at ``grid``, env steps since
    ``injection_step``: the value of the last training episode that ended there or before (each episode row holds
    the latest diagnostics window that ended at or before its own end, :mod:`otta_lib.agents.dreamer.family`), NaN
    before the first episode or where the window had no value. A table without ``column`` (a run that recorded no
    replay diagnostics) is a ``ValueError`` naming it."""
    _check_frame("table", table, "env_step", column)
    rows = _training_rows(table)
    x = rows["env_step"].to_numpy(dtype=float) - float(injection_step)
    values = rows[column].to_numpy(dtype=float)
    idx = np.searchsorted(x, np.asarray(grid, dtype=float), side="right") - 1
    return np.where(idx >= 0, values[np.clip(idx, 0, None)], np.nan) if len(x) else np.full(np.size(grid), np.nan)


def window_rows(table: pd.DataFrame, columns: Sequence[str] = REPLAY_DIAGNOSTICS) -> pd.DataFrame:
    """The training rows of one run that start a new diagnostics window: consecutive episodes that read the same
    window (every ``columns`` value equal to the previous row's, NaN equal to NaN) are one, so that a window is
    counted once whatever the number of episodes ending in it (a window no episode ended in is not seen)."""
    columns = list(columns)
    _check_frame("table", table, "env_step", *columns)
    rows = _training_rows(table)
    values = rows[columns].to_numpy(dtype=float)
    if not len(values):
        return rows
    same = (values[1:] == values[:-1]) | (np.isnan(values[1:]) & np.isnan(values[:-1]))
    new = np.concatenate([[True], ~same.all(axis=1)])
    return rows[new & ~np.isnan(values).all(axis=1)]


def window_summary(table: pd.DataFrame, *, injection_step: float) -> pd.DataFrame:
    """The mean over one run's diagnostics windows (:func:`window_rows`) of every replay diagnostic
    (:data:`~otta_lib.agents.dreamer.diagnostics.REPLAY_DIAGNOSTICS`), before the injection (windows read by
    episodes that ended at or before ``injection_step``) and after it: two rows, ``when`` = ``"before"`` /
    ``"after"``, with ``windows`` (how many) and one column per diagnostic (NaN where no window)."""
    rows = window_rows(table)
    after = rows["env_step"].to_numpy(dtype=float) > float(injection_step)
    out = []
    for when, mask in (("before", ~after), ("after", after)):
        part = rows[mask]
        out.append({"when": when, "windows": len(part),
                    **{c: float(part[c].mean()) if len(part) else math.nan for c in REPLAY_DIAGNOSTICS}})
    return pd.DataFrame(out)


def visits_by_age(summary: Mapping) -> pd.DataFrame:
    """A run's ``replay_visits_by_age`` (its manifest's;
    :meth:`~otta_lib.agents.dreamer.diagnostics.ReplayRecord.visits_by_age`) as one row per age bin: ``age_lo``, ``age_hi`` (exclusive), ``age_mid`` (env steps since the step was
    written, over all sub-envs), ``rows`` (steps stored), ``post_rows`` (of them post-novelty), ``visits`` (times
    they were replayed) and ``visits_per_row`` (NaN for an empty bin). The summary's own check must hold: the bins'
    visits plus those of overwritten steps are all visits ever made; anything else is a ``ValueError``."""
    if not isinstance(summary, Mapping):
        raise ValueError(f"summary must be a replay_visits_by_age mapping, got {type(summary).__name__}")
    missing = [k for k in _VISIT_KEYS if k not in summary]
    if missing:
        raise ValueError(f"replay_visits_by_age lacks {missing}; it needs {list(_VISIT_KEYS)}")
    width = summary["age_bin_width"]
    if isinstance(width, bool) or not isinstance(width, int) or width < 1:
        raise ValueError(f"age_bin_width must be a positive int, got {width!r}")
    lengths = {k: len(summary[k]) for k in ("age_lo", "rows", "post_rows", "visits")}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"replay_visits_by_age's bins disagree in length: {lengths}")
    frame = pd.DataFrame({k: np.asarray(summary[k], dtype=np.int64) for k in ("age_lo", "rows", "post_rows", "visits")})
    if int(frame["visits"].sum()) + int(summary["evicted_visits"]) != int(summary["total_visits"]):
        raise ValueError(f"replay_visits_by_age does not add up: {int(frame['visits'].sum())} visits in the bins + "
                         f"{summary['evicted_visits']} of overwritten steps != {summary['total_visits']} in all")
    frame.insert(1, "age_hi", frame["age_lo"] + width)
    frame.insert(2, "age_mid", frame["age_lo"] + width / 2)
    frame["visits_per_row"] = frame["visits"] / frame["rows"].where(frame["rows"] > 0)  # NaN for an empty bin
    return frame


def visits_on_grid(summaries: Sequence[Mapping], ages) -> np.ndarray:
    """Visits per stored step against age for several runs on one grid of ``ages`` (env steps): each run's
    :func:`visits_by_age` ``visits_per_row`` at its bins' midpoints, linearly interpolated to ``ages`` (exact at a
    midpoint; NaN outside the run's first and last non-empty bin). Returns ``(runs, points)``."""
    ages = np.asarray(ages, dtype=float)
    out = np.full((len(summaries), ages.size), np.nan)
    for i, summary in enumerate(summaries):
        frame = visits_by_age(summary)
        frame = frame[frame["rows"] > 0]
        if len(frame):
            out[i] = np.interp(ages, frame["age_mid"], frame["visits_per_row"], left=np.nan, right=np.nan)
    return out


def visits_summary(summary: Mapping) -> dict:
    """A run's ``replay_visits_by_age`` in a few numbers: replays per stored step in its youngest and its oldest
    non-empty bin (``youngest_per_row``, ``oldest_per_row``); the share of the stored steps' visits that went to
    bins holding only post-novelty steps (``post_visit_share``) beside those bins' share of the stored steps
    (``post_row_share``) -- the bin the injection falls in counts for neither, so both are lower bounds, and a
    sampler that favours post-novelty data shows as the first above the second -- and the share of all visits made
    to steps overwritten before the end (``evicted_share``). NaN where there is nothing to divide."""
    frame = visits_by_age(summary)
    stored = frame[frame["rows"] > 0]
    post = stored[stored["post_rows"] == stored["rows"]]
    visits, rows = stored["visits"].sum(), stored["rows"].sum()
    total = int(summary["total_visits"])
    return {"youngest_per_row": float(stored["visits_per_row"].iloc[0]) if len(stored) else math.nan,
            "oldest_per_row": float(stored["visits_per_row"].iloc[-1]) if len(stored) else math.nan,
            "post_visit_share": float(post["visits"].sum() / visits) if visits else math.nan,
            "post_row_share": float(post["rows"].sum() / rows) if rows else math.nan,
            "evicted_share": int(summary["evicted_visits"]) / total if total else math.nan}


# --------------------------------------------------------------------------------------------------- the study
def read_sampling_cost(path) -> tuple[pd.DataFrame, dict]:
    """The replay-selector benchmark (``otta bench dreamer-selectors``, ``data/bench/dreamer_selectors.json``) as
    ``(table, info)``: one row per agent of :data:`AGENTS` present, with ``cpu_s_per_update`` (median CPU seconds
    of a full update), its ``cpu_s_min`` / ``cpu_s_max`` over the repeats, ``ratio_to_uniform`` and
    ``selector_share_of_update`` (the share of an update spent drawing from the replay and writing priorities
    back); ``info`` holds ``targets``, ``machine``, ``load_average_at_end``, ``updates``, ``repeats`` and
    ``benchmark`` as the file has them. A missing file is a ``FileNotFoundError``; a file without those fields a
    ``ValueError`` naming what is missing."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not JSON ({err})") from None
    missing = [k for k in ("rows", "targets") if k not in data]
    if missing:
        raise ValueError(f"{path}: no {missing}; a selector benchmark has 'rows' (one per agent) and 'targets'")
    rows = []
    for agent in AGENTS:
        if agent not in data["rows"]:
            continue
        row = data["rows"][agent]
        lacking = [k for k in _BENCH_ROW if k not in row]
        if lacking:
            raise ValueError(f"{path}: row {agent!r} lacks {lacking}")
        rows.append({"agent": agent, "cpu_s_per_update": float(row["cpu_s_per_update"]),
                     "cpu_s_min": float(min(row["cpu_s_per_update_all"])),
                     "cpu_s_max": float(max(row["cpu_s_per_update_all"])),
                     "ratio_to_uniform": float(row["ratio_to_uniform"]),
                     "selector_share_of_update": float(row["selector_share_of_update"])})
    if not rows:
        raise ValueError(f"{path}: none of the study's agents {list(AGENTS)} in its rows {sorted(data['rows'])}")
    info = {k: data.get(k) for k in ("benchmark", "targets", "machine", "load_average_at_end", "updates", "repeats")}
    return pd.DataFrame(rows), info


def _steps(n: int) -> str:
    """A step count as the tables print budgets: 768, 200k, 2M."""
    for size, suffix in ((1_000_000, "M"), (1_000, "k")):
        if n >= size:
            return f"{n / size:g}{suffix}"
    return str(n)


def scale_table(scale: str, experiment: str = "dops") -> pd.DataFrame:
    """The study's tasks at ``scale`` beside the thesis's (the ``paper`` preset), one row per task of either,
    paired by name: env, grid, steps before and after the injection, seeds, parallel envs and evaluation on each
    side, "—" where a side does not run the task. (:func:`otta_lib.reports.scale_table` pairs tasks by position
    and needs as many at both scales; chapter 5's ``small`` keeps one of the thesis's six.) Read from the sweeps
    the runner executes, so it cannot drift from the runs."""
    from otta_lib.experiments.presets import sweep
    from otta_lib.experiments.spec import SCALES

    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; allowed: {list(SCALES)}")

    def tasks(s: str) -> dict:
        seen: dict = {}
        for spec in sweep(experiment, s):
            seen.setdefault(spec.novelty, []).append(spec)
        return seen

    def describe(specs) -> dict:
        if not specs:
            return dict.fromkeys(("env", "before", "after", "seeds", "envs", "evaluation"), "—")
        first = specs[0]
        env = (f"{first.env} {first.size}×{first.size}" if first.size else "dm_control (state)")
        evaluation = (f"{first.eval_episodes} episodes every {_steps(first.eval_every)} steps" if first.eval_every
                      else f"{first.eval_episodes} episodes at the injection only")
        return {"env": env, "before": _steps(first.pre_steps), "after": _steps(first.post_steps),
                "seeds": len({s.seed for s in specs}), "envs": first.n_envs, "evaluation": evaluation}

    ours, thesis = tasks(scale), tasks("paper")
    rows = []
    for novelty in list(ours) + [n for n in thesis if n not in ours]:
        a, b = describe(ours.get(novelty)), describe(thesis.get(novelty))
        rows.append({"task": novelty, **{f"{k} ({scale})": v for k, v in a.items()},
                     **{f"{k} (thesis)": v for k, v in b.items()}})
    order = ["task"] + [f"{k} ({side})" for k in ("env", "before", "after", "seeds", "envs", "evaluation")
                        for side in (scale, "thesis")]
    return pd.DataFrame(rows)[order]


def run_settings(specs: Sequence) -> pd.DataFrame:
    """What each agent of a sweep trains with, one row per (task, agent): the budgets and envs, the Dreamer model
    and its update (GRU and latent sizes, batch, train ratio, learning rates, replay capacity, critic loss) and the
    replay scheme's own settings (Curious Replay's constants; DOPS' uniform share of a batch and overlap W), read
    from each spec's resolved agent configuration; ``seeds`` counts the specs of the row."""
    rows = {}
    for s in specs:
        config = s.agent_config()
        d, o = config.dreamer, dict(config.options)
        replay = ("uniform" if s.agent == "dreamerv3" else
                  f"CR c={o['cr_c']:g}, β={o['cr_beta']:g}, α={o['cr_alpha']:g}, ε={o['cr_eps']:g}"
                  + (f"; {1 - o['dops_uniform']:.0%} CR + {o['dops_uniform']:.0%} uniform, W={o['dops_overlap']:g}"
                     if "dops_uniform" in o else ""))
        key = (s.novelty, s.agent)
        if key in rows:
            rows[key]["seeds"] += 1
            continue
        rows[key] = {"task": s.novelty, "agent": LABELS.get(s.agent, s.agent), "steps before": s.pre_steps,
                     "steps after": s.post_steps, "envs": s.n_envs,
                     "model": f"GRU {d.size.deter}, {d.size.stoch}x{d.size.classes} latents, {d.size.units} units",
                     "update": (f"batch {d.batch_size}x{d.seq_len}, train ratio {d.train_ratio:g}, rates "
                                f"{d.wm_lr:g}/{d.actor_lr:g}/{d.critic_lr:g}, replay {d.capacity:,} steps"),
                     "critic loss": d.critic_loss, "replay": replay, "observation": config.observation, "seeds": 1}
    return pd.DataFrame(list(rows.values()))


def sweep_coverage(specs: Sequence, run_ids) -> pd.DataFrame:
    """Which runs of a sweep are there: one row per (task, agent) of ``specs`` with ``expected`` (specs), ``present``
    (of them, in ``run_ids``) and ``missing seeds`` (a list, empty when complete), in the sweep's order. Runs in
    ``run_ids`` that no spec names are not counted (the notebook reads only the sweep's own)."""
    present = set(run_ids)
    rows: dict = {}
    for s in specs:
        row = rows.setdefault((s.novelty, s.agent), {"task": s.novelty, "agent": s.agent, "expected": 0,
                                                     "present": 0, "missing seeds": []})
        row["expected"] += 1
        if s.run_id in present:
            row["present"] += 1
        else:
            row["missing seeds"].append(s.seed)
    return pd.DataFrame(list(rows.values()), columns=["task", "agent", "expected", "present", "missing seeds"])


def missing_runs_text(coverage: pd.DataFrame, *, labels: Mapping[str, str] = LABELS, where: str = "data_dir") -> str:
    """One sentence on which runs of a sweep are there, from :func:`sweep_coverage`: "All 15 runs of the sweep are
    in WHERE." or "7 of 9 runs of the sweep are in WHERE; missing: every run of DOPS; every run on TASK; TASK,
    AGENT: seeds 3, 4. The tables and figures below use the runs there are." An agent or a task with no run at all
    is named once, not cell by cell; ``labels`` names the agents."""
    _check_frame("coverage", coverage, "task", "agent", "expected", "present", "missing seeds")
    expected, present = int(coverage["expected"].sum()), int(coverage["present"].sum())
    if present == expected:
        return f"All {expected} runs of the sweep are in {where}."
    name = lambda a: labels.get(a, a)  # noqa: E731
    by_agent = coverage.groupby("agent", sort=False)["present"].sum()
    by_task = coverage.groupby("task", sort=False)["present"].sum()
    gone_agents = [a for a, n in by_agent.items() if n == 0]
    gone_tasks = [t for t, n in by_task.items() if n == 0]
    parts = [f"every run of {name(a)}" for a in gone_agents] + [f"every run on {t}" for t in gone_tasks]
    for _, row in coverage.iterrows():
        if row["missing seeds"] and row["agent"] not in gone_agents and row["task"] not in gone_tasks:
            seeds = ", ".join(str(s) for s in row["missing seeds"])
            parts.append(f"{row['task']}, {name(row['agent'])}: seed{'s' if len(row['missing seeds']) > 1 else ''} "
                         f"{seeds}")
    return (f"{present} of {expected} runs of the sweep are in {where}; missing: {'; '.join(parts)}. The tables and "
            f"figures below use the runs there are.")
