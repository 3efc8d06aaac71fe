"""The cbwm-scenes pilot's table and curves, from its shards.

    PYTHONPATH=$PWD python data/pilots/cbwm-scenes/analyse.py

Writes ``table.csv`` (one row per run: the bar, when the last-``WINDOW`` mean reached it, where the run stopped,
its CPU cost per 10k env steps, and beside it the env steps ``cbwm.SCALES["small"]`` gives the online phase
that plays the task) and ``curves.png`` (each task's runs against env steps, with the bar and that budget).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from pilot import TASKS, WINDOW  # noqa: E402


def phase_budgets() -> dict[str, int]:
    """Per pilot task, the env steps ``small`` gives the protocol's online phase that plays it (what the pilot
    sizes): T1 is the source phase's task, each T2 its pair's adapt phase's."""
    from otta_lib.experiments import cbwm

    steps = cbwm.SCALES["small"].online.steps
    return {task: int(steps[phase]) for task, (_, phase) in TASKS.items()}


def runs_table(budgets: dict[str, int]) -> pd.DataFrame:
    rows = []
    for path in sorted((HERE / "runs").glob("*.json")):
        record = json.loads(path.read_text())
        reached = record["reached_step"]
        steps = max(record["env_steps"], 1)
        budget = budgets[record["task"]]
        rows.append({"task": record["task"], "seed": record["seed"], "plays": record["plays"],
                     "bar": record["bar"], "reached_step": np.inf if reached is None else reached,
                     "within_phase_budget": reached is not None and reached <= budget, "phase_budget": budget,
                     "stopped": record["stopped"], "env_steps": record["env_steps"],
                     "final_mean": record["final_mean"], "episodes": record["episodes"],
                     "world_model_updates": record["world_model_updates"],
                     "cpu_min_per_10k": record["cpu_s"] / 60 * 10_000 / steps, "commit": record["commit"][:7]})
    return pd.DataFrame(rows)


def plot(runs: pd.DataFrame, budgets: dict[str, int]) -> None:
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    tasks = list(TASKS)
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        group = runs[runs["task"] == task]
        if group.empty:
            ax.set_axis_off()
            ax.text(0.5, 0.5, f"{task}: not run", ha="center", va="center", transform=ax.transAxes)
            continue
        for _, row in group.iterrows():
            table = pd.read_parquet(HERE / "runs" / f"{task}-s{row['seed']}.parquet")
            train = table[~table["eval"].astype(bool)]
            ax.plot(train["env_step"], train["ret"].rolling(WINDOW).mean(), lw=1, label=f"seed {row['seed']}")
        ax.axhline(group["bar"].iloc[0], ls="--", color="k", lw=0.8, label="bar: 95% of the expert")
        ax.axvline(budgets[task], ls=":", color="k", lw=0.8, label=f"small's phase budget ({budgets[task]:,})")
        ax.set(title=f"{task} ({TASKS[task][1]} phase's task), from scratch", xlabel="env steps",
               ylabel=f"mean return, last {WINDOW} episodes")
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1e3:.0f}k"))
        ax.legend(fontsize=6)
    fig.suptitle("cbwm-scenes pilot: chapter 7's pixel DreamerV3 (small) on its scene tasks")
    fig.tight_layout()
    fig.savefig(HERE / "curves.png", dpi=110)


if __name__ == "__main__":
    budgets = phase_budgets()
    runs = runs_table(budgets)
    runs.to_csv(HERE / "table.csv", index=False)
    pd.set_option("display.width", 200)
    print(runs.round(3).to_string(index=False))
    if len(runs):
        plot(runs, budgets)
