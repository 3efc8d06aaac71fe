"""The dreamer-small pilot's table and curves, from its shards and the shipped PPO runs.

    PYTHONPATH=$PWD python data/pilots/dreamer-small/analyse.py

Writes ``ppo.csv`` (PPO per task and seed: its last-window source return and the env step it reached the bar),
``runs.csv`` (one row per pilot run: when it reached the bar, whether it held, its CPU cost, and what it was
doing at its end: policy entropy and critic value), ``table.csv`` (per candidate and task: seeds that reached
the bar within half of PPO's median steps, against the goal's 4 of 5) and ``curves.png``.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent.parent
import sys  # noqa: E402

sys.path.insert(0, str(HERE))
from pilot import BARS, TASKS  # noqa: E402

# PPO's runs of each task's source phase at small (chapter 3's DoorKey: 4 envs; see pilot.TASKS)
PPO = {"lava": "data/runs/worldcloner/small/LavaProof-*-ppo-seed*.parquet",
       "doorkey": "data/runs/novgrid/small/DoorKeyChange-*-ppo-seed*.parquet",
       "cartpole": "data/runs/exploration/small/CartpoleBalancePoleLengthIncrease-ppo-seed*.parquet"}


def training(table: pd.DataFrame) -> pd.DataFrame:
    return table[~table["eval"].astype(bool) & (table["phase"] == "pre")]


def reached_at(train: pd.DataFrame, bar: float, window: int) -> float:
    """The first env step at which the mean of the last ``window`` training episodes is at or above ``bar``."""
    rolling = train["ret"].rolling(window).mean().to_numpy()
    hit = np.flatnonzero(rolling >= bar)
    return float(train["env_step"].iloc[hit[0]]) if len(hit) else np.inf


def ppo_table() -> pd.DataFrame:
    rows = []
    for task, pattern in PPO.items():
        window = TASKS[task][3]
        for path in sorted(ROOT.glob(pattern)):
            train = training(pd.read_parquet(path))
            rows.append({"task": task, "seed": int(train["seed"].iloc[0]), "converged": train["ret"].tail(window).mean(),
                         "reached_step": reached_at(train, BARS[task], window)})
    return pd.DataFrame(rows)


def runs_table() -> pd.DataFrame:
    rows = []
    for path in sorted((HERE / "runs").glob("*.json")):
        record = json.loads(path.read_text())
        table = pd.read_parquet(path.with_suffix(".parquet"))
        train = training(table)
        tail = train.tail(record["window"])
        steps = max(record["env_steps"], 1)
        rows.append({"candidate": record["candidate"], "task": record["task"], "seed": record["seed"],
                     "reached_step": record["reached_step"] if record["reached_step"] is not None else np.inf,
                     "stopped": record["stopped"], "env_steps": record["env_steps"],
                     "final_mean": record["final_mean"], "held": bool(tail["ret"].mean() >= record["bar"]),
                     "world_model_updates": record["world_model_updates"],
                     "cpu_min_per_100k": record["cpu_s"] / 60 * 100_000 / steps,
                     "final_entropy": tail["policy_entropy"].mean(), "final_critic_value": tail["critic_value"].mean(),
                     "commit": record["commit"][:7]})
    return pd.DataFrame(rows)


# The goal per task: at least GOAL_SEEDS of PLANNED_SEEDS seeds reach the bar within half of PPO's median
# env steps, at no more than GOAL_CPU_MIN CPU-minutes per 100k env steps (the candidate's median run).
PLANNED_SEEDS, GOAL_SEEDS, GOAL_CPU_MIN = 5, 4, 30.0


def goal_verdict(within: int, seeds: int, cpu_min_per_100k: float) -> str:
    """'met', 'not met' or 'undecided' for one candidate on one task, from the seeds run so far.

    The seed count is decided before all seeds have run once the seeds still to run cannot change it: ``within``
    of ``seeds`` is already at the goal, or stays below it even if every remaining seed succeeded. The cost is
    decided by the runs made (a median over one run is still a measurement of that candidate's update cost).
    """
    if not 0 <= within <= seeds <= PLANNED_SEEDS:
        raise ValueError(f"need 0 <= within <= seeds <= {PLANNED_SEEDS}, got within={within}, seeds={seeds}")
    if cpu_min_per_100k > GOAL_CPU_MIN:
        return "not met"
    if within >= GOAL_SEEDS:
        return "met"
    if within + (PLANNED_SEEDS - seeds) < GOAL_SEEDS:
        return "not met"
    return "undecided"


def summary(runs: pd.DataFrame, ppo: pd.DataFrame) -> pd.DataFrame:
    ppo_steps = ppo.groupby("task")["reached_step"].median()
    rows = []
    for (candidate, task), group in runs.groupby(["candidate", "task"]):
        goal = ppo_steps[task] / 2
        within = int((group["reached_step"] <= goal).sum())
        cpu = group["cpu_min_per_100k"].median()
        rows.append({"candidate": candidate, "task": task, "seeds": len(group),
                     "reached_bar": int(np.isfinite(group["reached_step"]).sum()),
                     "within_half_of_ppo": within,
                     "median_reached_step": group["reached_step"].median(), "ppo_median_step": ppo_steps[task],
                     "goal_step": goal, "cpu_min_per_100k": cpu,
                     "goal": goal_verdict(within, len(group), cpu)})
    return pd.DataFrame(rows)


def plot(runs: pd.DataFrame, ppo_steps: pd.Series) -> None:
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    tasks = list(TASKS)
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.6))
    for ax, task in zip(axes, tasks):
        window = TASKS[task][3]
        for path in sorted(ROOT.glob(PPO[task])):
            train = training(pd.read_parquet(path))
            ax.plot(train["env_step"], train["ret"].rolling(window).mean(), color="0.7", lw=0.8)
        for _, row in runs[runs["task"] == task].iterrows():
            train = training(pd.read_parquet(HERE / "runs" / f"{row['candidate']}-{task}-s{row['seed']}.parquet"))
            ax.plot(train["env_step"], train["ret"].rolling(window).mean(), lw=1,
                    label=f"{row['candidate']} s{row['seed']}")
        ax.axhline(BARS[task], ls="--", color="k", lw=0.8)
        ax.axvline(ppo_steps[task] / 2, ls=":", color="k", lw=0.8)
        ax.set(title=f"{task}: DreamerV3 candidates vs PPO (grey)", xlabel="env steps",
               ylabel=f"mean return, last {window} episodes", xlim=(0, min(2 * ppo_steps[task], 400_000)))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1e3:.0f}k"))
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
    fig.suptitle("dreamer-small pilot: dashed = 95% of PPO's converged return, dotted = half PPO's median steps")
    fig.tight_layout()
    fig.savefig(HERE / "curves.png", dpi=110)


if __name__ == "__main__":
    ppo, runs = ppo_table(), runs_table()
    ppo.to_csv(HERE / "ppo.csv", index=False)
    runs.to_csv(HERE / "runs.csv", index=False)
    table = summary(runs, ppo)
    table.to_csv(HERE / "table.csv", index=False)
    pd.set_option("display.width", 200)
    print(ppo.round(4).to_string(index=False))
    print(runs.round(3).to_string(index=False))
    print(table.round(1).to_string(index=False))
    plot(runs, ppo.groupby("task")["reached_step"].median())
