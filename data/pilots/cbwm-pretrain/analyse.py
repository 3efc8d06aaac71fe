"""The cbwm-pretrain pilot's figure and tables, from its two arms' run folders.

    PYTHONPATH=$PWD python data/pilots/cbwm-pretrain/analyse.py

Writes ``curve.png`` (per arm: the validation loss against updates, with small's 3 epochs marked; the reward
head's mean prediction on the validation split's rewarded steps against their true mean; and where the
actor-critic is pre-trained, the critic's largest imagined value), ``curve.csv`` (both arms' pre-training
curves as the protocol wrote them, with an ``arm`` column) and ``source.csv`` (each arm's source phase on T1 from
its M0: per evaluation and per 10 training episodes, the mean return, the policy entropy, the critic's largest
imagined value and the updates), and prints both.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from pilot import ARMS, EPOCHS, SEED, VARIANT  # noqa: E402

LABELS = {"world-model": "world model only", "actor-critic": "world model + actor-critic",
          "source-40k": "world model + actor-critic, 40k source steps"}
SAME_M0 = {"source-40k"}    # its pretrain/ is a copy of the actor-critic arm's: one curve


def run_dir(arm: str) -> Path:
    return HERE / ARMS[arm][0] / f"seed{SEED}" / VARIANT


def curves() -> pd.DataFrame:
    frames = []
    for arm in ARMS:
        if arm in SAME_M0:
            continue
        path = run_dir(arm) / "pretrain" / "curve.csv"
        if path.exists():
            frames.append(pd.read_csv(path).assign(arm=arm))
    curve = pd.concat(frames, ignore_index=True)
    for name in ("policy_entropy", "critic_value_max"):    # the world-model arm ran before the code wrote them
        if name not in curve:
            curve[name] = float("nan")
    return curve


def source_table() -> pd.DataFrame:
    """Each arm's source phase, a row per evaluation (mean return over its episodes) and per block of 10
    training episodes (their mean return), with the agent's diagnostics at that point."""
    frames = []
    keep = ["world_model_updates", "policy_entropy", "critic_value_max", "wm_loss"]
    for arm in ARMS:
        path = run_dir(arm) / "SpatialScene" / "source" / "episodes.parquet"
        if not path.exists():
            continue
        table = pd.read_parquet(path)
        evals = (table[table["eval"]].groupby("env_step")
                 .agg(ret=("ret", "mean"), episodes=("ret", "size"), **{k: (k, "last") for k in keep})
                 .reset_index().assign(kind="evaluation"))
        train = table[~table["eval"]].reset_index(drop=True)
        train["block"] = train.index // 10
        blocks = (train.groupby("block").agg(env_step=("env_step", "last"), ret=("ret", "mean"),
                                             episodes=("ret", "size"), **{k: (k, "last") for k in keep})
                  .reset_index(drop=True).assign(kind="training (10 episodes)"))
        frames.append(pd.concat([evals, blocks]).assign(arm=arm).sort_values(["env_step", "kind"]))
    if not frames:
        return pd.DataFrame()
    out = pd.concat(frames, ignore_index=True)
    return out[["arm", "kind", "env_step", "ret", "episodes", *keep]]


def plot(curve: pd.DataFrame) -> None:
    import matplotlib.pyplot as plt

    fig, (loss_ax, reward_ax, critic_ax) = plt.subplots(1, 3, figsize=(15, 3.8), sharex=True)
    for arm, group in curve.groupby("arm", sort=False):
        label = LABELS[arm]
        loss_ax.plot(group["update"], group["loss"], label=label)
        line, = reward_ax.plot(group["update"], group["reward_pred_rewarded"], label=f"{label}: rewarded steps")
        reward_ax.plot(group["update"], group["reward_pred_unrewarded"], ls=":", color=line.get_color(),
                       label=f"{label}: other steps (true 0)")
        if group["critic_value_max"].notna().any():
            critic_ax.plot(group["update"], group["critic_value_max"], label=f"{label}: critic's largest value")
            critic_ax.plot(group["update"], group["policy_entropy"], ls=":", label=f"{label}: policy entropy")
    reward_ax.plot(curve["update"], curve["reward_true_rewarded"], ls="--", color="k", lw=0.8,
                   label="true mean on rewarded steps")
    per_epoch = curve.loc[curve["epoch"] == 1.0, "update"].iloc[0]
    loss_ax.set(yscale="log", ylabel="validation loss per step (nats)", title="M0's validation loss")
    reward_ax.set(ylabel="mean reward on the validation split", title="M0's reward head")
    critic_ax.set(ylabel="value (return units) / entropy (nats)",
                  title="actor-critic in pre-training (imagined from the batch)")
    for ax in (loss_ax, reward_ax, critic_ax):
        ax.axvline(3 * per_epoch, ls=":", color="grey", lw=0.8, label="small's 3 epochs")
        ax.set_xlabel("pre-training updates (batch 16 x 32)")
        ax.legend(fontsize=6)
    fig.suptitle(f"cbwm-pretrain pilot: pixel DreamerV3 small, seed {SEED}, {EPOCHS} epochs over small's dataset")
    fig.tight_layout()
    fig.savefig(HERE / "curve.png", dpi=110)


if __name__ == "__main__":
    curve = curves()
    curve.to_csv(HERE / "curve.csv", index=False)
    pd.set_option("display.width", 220)
    columns = ["arm", "epoch", "update", "loss", "reward", "reward_pred_rewarded", "reward_pred_unrewarded",
               "policy_entropy", "critic_value_max"]
    print(curve[curve["epoch"] % 5 == 0][columns].round(3).to_string(index=False))
    plot(curve)
    source = source_table()
    source.to_csv(HERE / "source.csv", index=False)
    print(source.round(4).to_string(index=False))
