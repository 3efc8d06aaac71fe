"""The cbwm-actions pilot's table and figure, from its run folders.

    PYTHONPATH=$PWD python data/pilots/cbwm-actions/analyse.py

Writes ``source.csv``: for each arm that learns T1 (``scratch``, ``source-all``, ``source-wm``), per 2,500 env
steps of training, the episodes that ended there, their mean return and success rate, and the agent's policy
entropy, critic's largest imagined value and world-model updates at the bin's last episode; and ``curves.png``
(the training success rate and the policy entropy against env steps, one line per arm). Prints both tables
(``random.csv`` too).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
BIN = 2_500
ARMS = {"scratch": HERE / "runs-scratch" / "T1-s0.parquet",
        "source-all": HERE / "runs-m0" / "source-all" / "episodes.parquet",
        "source-wm": HERE / "runs-m0" / "source-wm" / "episodes.parquet"}
LABELS = {"scratch": "from scratch", "source-all": "from M0, every network", "source-wm": "from M0, world model only"}
KEEP = ["policy_entropy", "critic_value_max", "world_model_updates"]


def binned(table: pd.DataFrame) -> pd.DataFrame:
    train = table[~table["eval"].astype(bool)].copy()
    train["bin_end"] = (train["env_step"] // BIN + 1) * BIN
    return (train.groupby("bin_end")
            .agg(episodes=("ret", "size"), mean_return=("ret", "mean"), success_rate=("ret", lambda r: (r > 0).mean()),
                 **{k: (k, "last") for k in KEEP if k in train})
            .reset_index())


def source_table() -> pd.DataFrame:
    frames = [binned(pd.read_parquet(path)).assign(arm=arm) for arm, path in ARMS.items() if path.exists()]
    if not frames:
        return pd.DataFrame()
    out = pd.concat(frames, ignore_index=True)
    return out[["arm", "bin_end", "episodes", "mean_return", "success_rate", *[k for k in KEEP if k in out]]]


def plot(table: pd.DataFrame) -> None:
    import matplotlib.pyplot as plt

    fig, (succ_ax, ent_ax) = plt.subplots(1, 2, figsize=(11, 3.8), sharex=True)
    for arm, group in table.groupby("arm", sort=False):
        succ_ax.plot(group["bin_end"], group["success_rate"], marker="o", label=LABELS[arm])
        if "policy_entropy" in group:
            ent_ax.plot(group["bin_end"], group["policy_entropy"], marker="o", label=LABELS[arm])
    ent_ax.axhline(np.log(5), color="grey", ls=":", label="uniform over 5 actions")
    succ_ax.set(title="T1 (SpatialScene): training episodes that succeed", xlabel="env steps",
                ylabel=f"success rate per {BIN:,} env steps")
    ent_ax.set(title="Policy entropy", xlabel="env steps", ylabel="entropy (nats)")
    for ax in (succ_ax, ent_ax):
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(HERE / "curves.png", dpi=120)
    plt.close(fig)


def main() -> int:
    pd.set_option("display.width", 200)
    if (HERE / "random.csv").exists():
        print(pd.read_csv(HERE / "random.csv").to_string(index=False))
    table = source_table()
    if table.empty:
        print("no arm has run yet")
        return 0
    table.to_csv(HERE / "source.csv", index=False, float_format="%.4g")
    print(table.to_string(index=False))
    plot(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
