"""Summarise the LavaHurts diagnosis runs (``runs/*.csv`` from diagnose.py): ``table.csv`` and ``curves.png``.

Per run: whether and when it recovered (the first rollout with a goal reached after the injection, and the step by which it recovered), when lava deaths stopped, the share of
time-outs after that, and the start state's most likely action at the end. A run *recovered* at the first rollout
by which, over the rollouts of the last 20k steps, at least half of the episodes reached the goal. Per agent: recoveries out of runs
with a Wilson interval (otta_lib.stats).

    PYTHONPATH=$PWD python data/pilots/worldcloner-lavahurts/analyse.py
"""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
ROLLOUT = 1536
ACTIONS = ("left", "right", "forward", "pickup", "drop", "toggle", "done")


def summarise(name: str, rows: pd.DataFrame, record: dict) -> dict:
    injection = record["spec"]["pre_steps"]
    # rollouts wholly after the injection (3 sub-envs x 512 steps = 1,536 real steps each)
    post = rows[rows["env_step"] - ROLLOUT >= injection].reset_index(drop=True)
    episodes = post[["goal", "lava", "timeout"]].sum(axis=1).replace(0, np.nan)
    goal_share = (post["goal"] / episodes).fillna(0.0)
    first_goal = post.loc[post["goal"] > 0, "env_step"].min()
    # recovered: the first rollout by which goals were reached in at least half of the episodes of the rollouts
    # of the last 20k steps (about 13 rollouts)
    window = max(1, int(round(20_000 / ROLLOUT)))
    sustained = goal_share.rolling(window, min_periods=window).mean() >= 0.5
    recovered_at = post.loc[sustained, "env_step"].min()
    lava_rows = post.loc[post["lava"] > 0, "env_step"]
    last = post.tail(10)
    probs = last[[f"p_start_{a}" for a in ACTIONS]].mean()
    return {"run": name, "agent": name.rsplit("-s", 1)[0], "seed": int(name.rsplit("-s", 1)[1]),
            "post_steps": int(post["env_step"].max() - injection) if len(post) else 0,
            "first_goal_after": float(first_goal - injection) if pd.notna(first_goal) else np.nan,
            "recovered_after": float(recovered_at - injection) if pd.notna(recovered_at) else np.nan,
            "lava_deaths_last_seen_after": float(lava_rows.max() - injection) if len(lava_rows) else np.nan,
            "timeout_share_last_50k": float(post.loc[post["env_step"] > post["env_step"].max() - 50_000,
                                                     "timeout"].sum()
                                            / max(1, post.loc[post["env_step"] > post["env_step"].max() - 50_000,
                                                              ["goal", "lava", "timeout"]].to_numpy().sum())),
            "start_action_at_end": str(probs.idxmax()).removeprefix("p_start_"),
            "start_action_prob_at_end": float(probs.max()),
            "entropy_at_end": float(last["entropy"].mean()),
            "value_at_start_at_end": float(last["value_at_start"].mean()),
            "identical_to_shipped_episodes": record.get("prefix_episodes_identical"),
            "cpu": record.get("cpu", "not recorded")}


def main() -> None:
    from otta_lib import stats

    runs = sorted((HERE / "runs").glob("*.csv"))
    summaries, curves = [], {}
    for path in runs:
        record = json.loads(path.with_suffix(".json").read_text())
        rows = pd.read_csv(path)
        summaries.append(summarise(path.stem, rows, record))
        curves[path.stem] = (rows, record["spec"]["pre_steps"])
    table = pd.DataFrame(summaries)
    table.to_csv(HERE / "table.csv", index=False)
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(table.drop(columns=["cpu"]).to_string(index=False))
    for agent, group in table.groupby("agent"):
        k, n = int(group["recovered_after"].notna().sum()), len(group)
        low, high = stats.wilson_interval(k, n)
        print(f"{agent}: recovered {k} of {n} within {group['post_steps'].min():,} post-novelty steps "
              f"(Wilson 95% [{low:.2f}, {high:.2f}])")
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for name, (rows, injection) in curves.items():
        x = (rows["env_step"] - injection) / 1000
        episodes = rows[["goal", "lava", "timeout"]].sum(axis=1).replace(0, np.nan)
        style = dict(lw=0.9, label=name, ls="-" if name.startswith("ppo-s") else "--")
        axes[0].plot(x, (rows["goal"] / episodes).rolling(10, min_periods=1).mean(), **style)
        axes[1].plot(x, (rows["timeout"] / episodes).rolling(10, min_periods=1).mean(), **style)
        axes[2].plot(x, rows["entropy"].rolling(10, min_periods=1).mean(), **style)
    axes[0].set_ylabel("episodes reaching\nthe goal (share)")
    axes[1].set_ylabel("episodes timing\nout (share)")
    axes[2].set_ylabel("policy entropy (nats)")
    axes[2].set_xlabel("env steps after the injection (thousands)")
    for ax in axes:
        ax.axvline(0, color="k", ls=":", lw=0.8)
    axes[0].legend(fontsize=6, ncol=4)
    fig.suptitle("LavaHurts (LavaShortcutMaze-6x6, small): how each run's episodes end after lava turns deadly")
    fig.tight_layout()
    fig.savefig(HERE / "curves.png", dpi=110)


if __name__ == "__main__":
    main()
