"""The report card of an agent's suite runs: its OTTA metrics beside the stored runs of the thesis's agents.

``notebooks/report_card.ipynb`` only calls these functions and shows what they return. Per suite task
(:data:`otta_lib.evaluation.suite.TASKS`), the references are the stored runs of the task's study at the same
scale (``data/runs/STUDY/SCALE``) whose settings equal the agent's runs' (grid, budgets, ``n_envs``, evaluation
schedule, episode limit; :func:`~otta_lib.evaluation.suite.setting`); a stored run made with other settings is
left out and counted.

The metrics are :func:`otta_lib.metrics.run_summary` per run, as Chapter 6's notebook computes them except that
the old solution's return comes from the evaluation at the injection for every agent (``no_adapt="eval"``): training
episodes, the exact injection step, the last ``LAST_N`` episodes of a phase for asymptotes (``LAST_N``: 100, or
the fewest a phase of any run of the task has), and "converged" meaning 90% of the best source plateau of the
task's *reference* runs, so that the bar does not move with the agent being graded (where no reference run
exists, 90% of the task's best possible return: 1 on NovGrid, 1000 on dm_control). Aggregates are IQMs with stratified-bootstrap 95% CIs (:mod:`otta_lib.stats`)
over the runs the thesis's filter keeps (Tr-AUC: runs that converged on the first task; adaptive efficiency: on
both); comparisons are probabilities of improvement over PPO with Newcombe's score interval
(:func:`otta_lib.stats.poi_score_interval`, trustworthy from 5 runs per side), and the verdict on "the agent
adapts better than PPO" is :func:`otta_lib.verdicts.verdict`'s, read from that CI.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from otta_lib import metrics, stats, verdicts
from otta_lib.agents import BASELINE
from otta_lib.evaluation.suite import EXPERIMENT, TASKS, SuiteTask, baseline_specs, setting, study_specs
from otta_lib.experiments import storage

NOTEBOOK = "report_card.ipynb"
WEIGHTING = "curve"  # Tr-AUC weighting, as in the chapters' notebooks: the area under the plotted curve
STUDY_SOURCES = {"exploration": "Chapter 4's exploration study (data/runs/exploration)",
                 "worldcloner": "Chapter 6's WorldCloner study (data/runs/worldcloner)"}
_OWN_LABELS = {"ppo": "PPO", "worldcloner": "WorldCloner", "dreamerv2": "DreamerV2", "dreamerv3": "DreamerV3"}
# What the card shows per run and over which runs (None: all; else the thesis's filter, stats.THESIS_CONDITIONING)
METRICS = {
    "source_asymptote": ("source plateau (return)", None),
    "resilience": ("resilience (return lost at the injection)", None),
    "one_shot_performance": ("one-shot performance (return)", None),
    "asymptotic_performance": ("target asymptote (return)", None),
    "adaptive_efficiency": ("adaptive efficiency (env steps)", "thesis"),
    "transfer_auc": (metrics.transfer_auc_label(WEIGHTING), "thesis"),
}
SHORTCUT_RATE = "shortcut discovery rate (share of runs)"
# The verdict rule's words, read as a statement about the agent rather than about a thesis claim
READING = {verdicts.REPRODUCED: "better than PPO", verdicts.NOT_REPRODUCED: "not better than PPO",
           verdicts.INCONCLUSIVE: "inconclusive", verdicts.NOT_TESTABLE: verdicts.NOT_TESTABLE}


def labels() -> dict[str, str]:
    """Display names of the thesis's agents (the exploration registry's, and chapter 6's)."""
    from otta_lib.agents.exploration import METHODS

    return {**{name: m.label for name, m in METHODS.items()}, **_OWN_LABELS}


def reference_agents(task: SuiteTask, suite: str) -> list[str]:
    """The study's agents on ``task``, without its controls (chapter 4's legacy reward-timing control)."""
    from otta_lib.experiments.presets import LEGACY_CONTROL

    return [a for a in dict.fromkeys(s.agent for s in study_specs(task, suite)) if a != LEGACY_CONTROL[0]]


@dataclass
class TaskRuns:
    """One suite task's runs: the agent's (run id -> table) and the references' (run id -> table, agent). The
    tables are :func:`otta_lib.metrics.prepare`'s, validated once for the several metrics read from each."""

    task: SuiteTask
    novelty: str
    template: object  # the study's PPO spec of the first seed: the task's settings
    seeds: list[int]
    agent: dict = field(default_factory=dict)
    references: dict = field(default_factory=dict)
    reference_agent: dict = field(default_factory=dict)
    excluded: dict = field(default_factory=dict)  # run id -> why it is not compared
    study_dir: Path | None = None
    study_note: str = ""


@dataclass
class Card:
    name: str
    factory: str
    suite: str
    data_dir: Path
    tasks: list[TaskRuns]

    @property
    def held(self) -> int:
        return sum(len(t.agent) for t in self.tasks)

    @property
    def expected(self) -> int:
        return sum(len(t.seeds) for t in self.tasks)

    def summary(self) -> str:
        """How many of the suite's runs the card holds, and where the references come from."""
        lines = [f"{self.name} ({self.factory}) at {self.suite} scale: the card holds {self.held} of the suite's "
                 f"{self.expected} runs ({len(self.tasks)} tasks x their studies' seeds)"
                 + ("" if self.held == self.expected else "; the rest are not run yet (the sweep resumes where it "
                                                         "stopped), and every number below is over the runs held")]
        for t in self.tasks:
            refs = pd.Series(t.reference_agent).value_counts()
            held = ", ".join(f"{labels().get(a, a)} {n}" for a, n in refs.items()) or "none"
            lines.append(f"- {t.task.category}: {t.novelty}, {len(t.agent)} of {len(t.seeds)} runs; references from "
                         f"{STUDY_SOURCES.get(t.task.study, t.task.study)} at {self.suite} scale: {held}"
                         + (f" ({t.study_note})" if t.study_note else "")
                         + (f"; {len(t.excluded)} stored runs left out (other settings)" if t.excluded else ""))
        return "\n".join(lines)


def _spec_of(folder: Path, run_id: str) -> dict:
    return storage.read_manifest(folder, run_id)["spec"]


def load(data_dir, suite: str, runs_dir) -> Card:
    """The agent's runs in ``data_dir`` (all valid, else storage's error naming every bad file) and, per task,
    the stored study runs in ``runs_dir/STUDY/SUITE`` that it is compared with."""
    data_dir, runs_dir = Path(data_dir), Path(runs_dir)
    table = storage.read_runs(data_dir, experiment=EXPERIMENT, scale=suite)
    run_ids = sorted(table["run_id"].unique())
    specs = {rid: _spec_of(data_dir, rid) for rid in run_ids}
    owners = {(s["agent_kwargs"].get("factory"), s["agent_kwargs"].get("name")) for s in specs.values()}
    if len(owners) != 1:
        raise ValueError(f"{data_dir} holds runs of {len(owners)} agents {sorted(owners)}; a card is one agent's")
    factory, name = owners.pop()
    by_run = dict(tuple(table.groupby("run_id")))
    studies = {}  # folder -> (its runs, their specs), read once however many tasks share the study
    tasks = []
    for task in TASKS:
        templates = {s.seed: s for s in baseline_specs(task, suite)}
        first = next(iter(templates.values()))
        t = TaskRuns(task=task, novelty=first.novelty, template=first, seeds=sorted(templates))
        for rid, spec in specs.items():
            if spec["novelty"] != t.novelty:
                continue
            template = templates.get(spec["seed"])
            if template is None or setting(spec) != setting(template):
                t.excluded[rid] = "the agent's run was made with other settings than the suite's now"
            else:
                t.agent[rid] = metrics.prepare(by_run[rid])
        folder = runs_dir / task.study / suite
        t.study_dir = folder
        if not folder.is_dir() or not any(not p.name.startswith(".") for p in folder.glob("*.parquet")):
            t.study_note = f"no stored runs of the {task.study} study at {suite} scale"
        else:
            if folder not in studies:
                runs = storage.read_runs(folder, experiment=task.study, scale=suite)
                studies[folder] = (runs, {rid: _spec_of(folder, rid) for rid in runs["run_id"].unique()})
            refs, ref_specs = studies[folder]
            wanted = set(reference_agents(task, suite))
            refs = refs[(refs["novelty"] == t.novelty) & refs["agent"].isin(wanted)]
            for rid, ref in refs.groupby("run_id"):
                if setting(ref_specs[rid]) != setting(first):
                    t.excluded[rid] = "stored with other settings than the suite's"
                    continue
                t.references[rid], t.reference_agent[rid] = metrics.prepare(ref), ref["agent"].iat[0]
            missing = [labels().get(a, a) for a in sorted(wanted - set(t.reference_agent.values()))]
            if missing:
                t.study_note = f"no runs yet of {', '.join(missing)}"
        tasks.append(t)
    return Card(name=name, factory=factory, suite=suite, data_dir=data_dir, tasks=tasks)


def suite_table(card: Card) -> pd.DataFrame:
    """The suite's tasks with their settings (as the agent ran them), the study they come from and the runs held."""
    rows = []
    for t in card.tasks:
        s = t.template
        rows.append({"category": t.task.category, "novelty": t.novelty, "env": s.env_id, "what changes": t.task.why,
                     "steps before": s.pre_steps, "steps after": s.post_steps, "envs per run": s.n_envs,
                     "eval every (steps)": s.eval_every, "seeds": ",".join(map(str, t.seeds)),
                     "references from": STUDY_SOURCES.get(t.task.study, t.task.study),
                     "agent runs held": len(t.agent), "reference runs": len(t.references)})
    return pd.DataFrame(rows)


# ------------------------------------------------------------------------------------------------ per-run metrics
def last_n(t: TaskRuns) -> int:
    """Episodes an asymptote averages on ``t``: 100, or the fewest training episodes a phase of any run has."""
    counts = [len(g) for table in [*t.agent.values(), *t.references.values()]
              for _, g in table[~table["eval"]].groupby("phase")]
    return max(1, min([100, *counts]))


def per_run(card: Card) -> pd.DataFrame:
    """Every run's metrics (:func:`otta_lib.metrics.run_summary`), the agent's and the references', one row each."""
    names = labels()
    rows = []
    for t in card.tasks:
        n = last_n(t)
        # the best reference source plateau; without reference runs the task's best possible return (MiniGrid's
        # 1, dm_control's 1000), never the graded agent's own runs, which would make any agent "converge"
        levels = [metrics.asymptotic_performance(x, phase="pre", last_n=n) for x in t.references.values()]
        reference = max((v for v in levels if np.isfinite(v)), default=1000.0 if t.template.is_control else 1.0)
        for is_agent, tables in ((True, t.agent), (False, t.references)):
            for rid, table in tables.items():
                # The old solution is read from the evaluation at the injection, for every agent alike: an agent
                # that updates within its first post-novelty episodes (A2C, Dreamer) has no frozen training
                # episodes there, and shortcut discovery and the efficiencies' rule would be undefined for it.
                row = metrics.run_summary(table, last_n=n, reference=reference, converge_threshold=0.9,
                                          eval_mode="stochastic", injection_step=t.template.pre_steps, start_step=0,
                                          weighting=WEIGHTING, no_adapt="eval")
                agent = row["agent"]
                rows.append({**row, "category": t.task.category, "study": t.task.study, "last_n": n,
                             "is_agent": is_agent, "algorithm": card.name if is_agent else names.get(agent, agent)})
    out = pd.DataFrame(rows)
    # a phase too short to tell (None) counts as not converged: such a run is in no conditioned comparison
    for col in ("converged_source", "converged_target"):
        out[col] = out[col].map(lambda v: bool(v) if v is not None else False)
    return out


def _order(card: Card, sub: pd.DataFrame) -> list[str]:
    """The agent first, then PPO, then the study's other agents in its order."""
    names = labels()
    base = names.get(BASELINE, BASELINE)
    others = [a for a in dict.fromkeys(sub.loc[~sub["is_agent"], "algorithm"]) if a != base]
    return [card.name] + ([base] if base in set(sub["algorithm"]) else []) + others


def _iqm(values, kept: int, reps: int) -> dict:
    values = np.asarray(values, dtype=float)
    values = values[~np.isnan(values)]
    if not len(values):  # no kept run, or the metric undefined on every one (n: the kept runs)
        return dict(estimate=math.nan, ci_low=math.nan, ci_high=math.nan, n_runs=kept)
    # under MIN_RUNS runs no interval is shown: skip the bootstrap (the point estimate does not depend on it)
    a = stats.aggregate({"x": values}, ("iqm",), reps=reps if len(values) >= stats.MIN_RUNS else 1,
                        seed=0).iloc[0]
    return dict(estimate=a["estimate"], ci_low=a["ci_low"], ci_high=a["ci_high"], n_runs=int(a["n_runs"]))


def metric_table(card: Card, runs: pd.DataFrame, reps: int) -> pd.DataFrame:
    """Per task, algorithm and metric: IQM [95% CI] over the runs its filter keeps, with the count (``cell``)."""
    rows = []
    for t in card.tasks:
        sub = runs[runs["novelty"] == t.novelty]
        for algorithm in _order(card, sub) if len(sub) else []:
            group = sub[sub["algorithm"] == algorithm]
            if group.empty:
                continue
            for metric, (label, on) in METRICS.items():
                on_t = stats.THESIS_CONDITIONING.get(metric, ()) if on == "thesis" else ()
                kept = stats.converged_runs(group, on=on_t) if on_t else group
                r = _iqm(kept[metric], len(kept), reps)
                rows.append({"category": t.task.category, "novelty": t.novelty, "algorithm": algorithm,
                             "metric": label, **r, "runs": len(group),
                             "conditioned_on": stats.conditioning_label(on_t or None)})
            if t.task.category == "shortcut":
                r = stats.rate(stats.converged_runs(group, on="source")["shortcut_discovered"].tolist())
                rows.append({"category": t.task.category, "novelty": t.novelty, "algorithm": algorithm,
                             "metric": SHORTCUT_RATE, "estimate": r["estimate"], "ci_low": r["ci_low"],
                             "ci_high": r["ci_high"], "n_runs": r["n_runs"], "runs": len(group),
                             "conditioned_on": stats.conditioning_label("source")})
    table = pd.DataFrame(rows)
    if len(table):
        table["cell"] = [stats.format_ci(r["estimate"], r["ci_low"], r["ci_high"], int(r["n_runs"]))
                         for _, r in table.iterrows()]
    return table


def _poi_runs(x, y, reps: int) -> dict:
    """P(X > Y) over two sets of per-run scores, with Newcombe's score interval (:func:`otta_lib.stats.
    poi_score_interval`: the percentile bootstrap holds only from 20 runs per side, the score interval from 5,
    by :mod:`otta_lib.coverage`); with no run on a side there is nothing to compare. ``reps`` is unused (kept
    for the callers' signature)."""
    x, y = (np.asarray(v, dtype=float) for v in (x, y))
    x, y = x[~np.isnan(x)], y[~np.isnan(y)]
    if min(len(x), len(y)) == 0:
        return dict(estimate=math.nan, ci_low=math.nan, ci_high=math.nan, n_x=len(x), n_y=len(y), interval="poi_score")
    return {**stats.poi_score_interval(x, y), "interval": "poi_score"}


def comparison_measure(t: TaskRuns) -> tuple[str, str]:
    """What the card compares on ``t``: shortcut discovery on the shortcut task (there the old path already meets
    the efficiency threshold), Tr-AUC (area under the plotted curve) elsewhere; and over which runs."""
    if t.task.category == "shortcut":
        return "shortcut_discovered", stats.conditioning_label("source")
    return "transfer_auc", stats.conditioning_label("thesis", "transfer_auc")


def improvement(card: Card, runs: pd.DataFrame, reps: int) -> pd.DataFrame:
    """P(algorithm > PPO) per task, the agent's first, on the task's comparison measure."""
    base = labels().get(BASELINE, BASELINE)
    rows = []
    for t in card.tasks:
        value, conditioned = comparison_measure(t)
        sub = stats.converged_runs(runs[runs["novelty"] == t.novelty], on="source")
        y = sub[sub["algorithm"] == base][value].astype(float)
        for algorithm in _order(card, runs[runs["novelty"] == t.novelty]) if (runs["novelty"] == t.novelty).any() else []:
            if algorithm == base:
                continue
            x = sub[sub["algorithm"] == algorithm][value].astype(float)
            p = _poi_runs(x, y, reps)
            rows.append({"category": t.task.category, "novelty": t.novelty, "algorithm": algorithm,
                         "measure": "shortcut discovery" if value == "shortcut_discovered" else
                         metrics.transfer_auc_label(WEIGHTING), **p, "conditioned_on": conditioned})
    table = pd.DataFrame(rows, columns=["category", "novelty", "algorithm", "measure", "estimate", "ci_low",
                                        "ci_high", "n_x", "n_y", "conditioned_on"])
    table["cell"] = [stats.format_ci(r) for _, r in table.iterrows()]
    return table


def untestable(t: TaskRuns, runs: pd.DataFrame) -> str | None:
    """Why "better than PPO" cannot be answered on ``t`` at this scale (None: it can)."""
    base = labels().get(BASELINE, BASELINE)
    ppo = runs[(runs["novelty"] == t.novelty) & (runs["algorithm"] == base)]
    if ppo.empty:
        return f"no stored PPO runs of the {t.task.study} study at this scale ({t.study_note or 'none comparable'})"
    if not ppo["converged_source"].any():
        return (f"PPO never learned the source task at this scale (source plateau at most "
                f"{ppo['source_asymptote'].max():.3g} over {len(ppo)} runs): no run to compare adaptation on")
    return None


def verdict_table(card: Card, runs: pd.DataFrame, poi: pd.DataFrame) -> pd.DataFrame:
    """Per task, the verdict rule of the chapters' ledgers on "the agent adapts better than PPO"."""
    rows = []
    for t in card.tasks:
        _, conditioned = comparison_measure(t)
        mine = poi[(poi["novelty"] == t.novelty) & (poi["algorithm"] == card.name)]
        measure = "shortcut discovery" if t.task.category == "shortcut" else metrics.transfer_auc_label(WEIGHTING)
        claim = verdicts.Claim(f"{card.name} adapts better than PPO on {t.novelty} ({t.task.category})", "better",
                               reference=STUDY_SOURCES.get(t.task.study, t.task.study),
                               measure=f"P({card.name} > PPO) on {measure}, {conditioned}")
        r = mine.iloc[0] if len(mine) else {"estimate": math.nan, "ci_low": math.nan, "ci_high": math.nan,
                                            "n_x": len(t.agent), "n_y": 0}
        row = claim.check({k: r[k] for k in ("estimate", "ci_low", "ci_high")} |
                          {"n_x": int(r["n_x"]), "n_y": int(r["n_y"])}, statistic="poi_score",
                          untestable=untestable(t, runs))
        rows.append(row)
    table = verdicts.ledger(rows).drop(columns=["thesis"]).rename(columns={"reference": "references from"})
    table.insert(table.columns.get_loc("verdict") + 1, "reading", table["verdict"].map(READING))
    return table


# ---------------------------------------------------------------------------------------------------- curves
def curves_figure(card: Card, runs: pd.DataFrame, reps: int):
    """The adaptation curves: per task, the IQM training return over runs on a grid of env steps since the
    injection, the agent's and PPO's with 95% CIs, the study's other agents as thin grey lines."""
    from otta_lib import plots

    base = labels().get(BASELINE, BASELINE)
    fig, axes, spare = plots.panel_grid(len(card.tasks), ncols=2, spare=len(card.tasks) % 2 == 1,
                                        panel_size=(3.9, 3.0))
    for ax, t in zip(axes, card.tasks):
        window = min(50, last_n(t))
        grid = np.linspace(-t.template.pre_steps, t.template.post_steps, 101)
        tables = {**t.agent, **t.references}
        sub = runs[runs["novelty"] == t.novelty]
        shown, others = {}, False
        for algorithm in _order(card, sub) if len(sub) else []:
            ids = sub[sub["algorithm"] == algorithm]["run_id"]
            if ids.empty:  # the agent has no run of this task yet (a partial sweep)
                continue
            arr = np.array([metrics.curve_on_grid(tables[r], grid, injection_step=t.template.pre_steps,
                                                  window=window) for r in ids])
            valid = ~np.isnan(arr).any(axis=0)
            if not valid.any():
                continue
            c = stats.iqm_curve({algorithm: arr[:, valid]}, steps=grid[valid], reps=reps, seed=0)
            if algorithm in (card.name, base):
                shown[f"{algorithm} ({len(ids)} runs)"] = (c["step"], c["estimate"], c["ci_low"], c["ci_high"])
            else:
                ax.plot(c["step"], c["estimate"], color="0.6", linewidth=0.8, alpha=0.7,
                        label=None if others else "other thesis agents (IQM)")
                others = True
        # the agent in the report card's colour, PPO in its own, on every panel (plots.AGENT_STYLES); the run
        # counts differ per task, so they go in the panel's title and the shared legend names the agents only
        counts = ", ".join(shown) or f"no runs of {card.name} yet"
        plots.learning_curves(shown, title=f"{t.task.category}: {t.novelty} ({t.template.env_id.split('/')[-1]})"
                              f"\n{counts}", ylabel=f"episode return ({window}-episode mean)", ax=ax, legend=False)
        for line in ax.get_lines():
            line.set_label(re.sub(r" \(\d+ runs?\)$", "", line.get_label()))
    fig.suptitle(f"Adaptation curves of {card.name} beside the thesis's agents ({card.suite} scale): IQM over runs "
                 f"of the training return, 95% CIs")
    fig.tight_layout()
    plots.legend_outside(fig, axes, spare_ax=spare, ncol=2)
    return fig


def figure_name(card: Card, what: str) -> str:
    return f"report_card_{card.name}_{card.suite}_{what}"


# -------------------------------------------------------------------------------------------------- executing
def execute_card(data_dir, suite: str, *, reps: int = 2000, runs_dir=None, output=None, figures_dir=None,
                 progress: bool = False) -> Path:
    """Execute ``notebooks/report_card.ipynb`` on the agent's runs in ``data_dir`` into ``output`` (default
    ``DATA_DIR/report_card.ipynb``), figures and CSV tables into ``figures_dir`` (default ``DATA_DIR/figures``).

    All or nothing, with the chapters' machinery (:mod:`otta_lib.reports`): papermill executes into a temporary
    folder; the notebook (volatile metadata stripped) and its files (tables normalised) are moved into place only
    when every cell ran; a failed cell is a :class:`~otta_lib.reports.ReportError` that leaves both untouched.
    """
    from otta_lib import reports

    reports.check_scale(suite)
    reports.check_reps(reps)
    data = Path(data_dir)
    if not data.is_dir() or not any(not p.name.startswith(".") for p in data.glob("*.parquet")):
        raise FileNotFoundError(f"{data}: no run shards of an agent; run `otta evaluate AGENT --suite {suite}` first")
    runs = Path(runs_dir) if runs_dir is not None else reports.REPO / "data" / "runs"
    output = Path(output) if output is not None else data / NOTEBOOK
    figures = Path(figures_dir) if figures_dir is not None else data / "figures"
    recorded = {"scale": suite, "reps": reps, "progress": False, "data_dir": reports._relative_to_notebooks(data),
                "figures_dir": reports._relative_to_notebooks(figures),
                "runs_dir": reports._relative_to_notebooks(runs)}
    return reports.run_notebook(reports.REPO / "notebooks" / NOTEBOOK, output, figures, recorded,
                                {"data_dir": str(data.resolve()), "runs_dir": str(runs.resolve())},
                                f"{data}, {suite} scale", progress=progress)


def manifests(data_dir) -> list[dict]:
    """The agent's run manifests (for the card's "about these runs")."""
    return [json.loads(p.read_text()) for p in sorted(Path(data_dir).glob("*.json")) if not p.name.startswith(".")]
