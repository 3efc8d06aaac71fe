"""Whole-run diagnosis of chapter 6's LavaHurts failure (issue 34, section 3): why do WorldCloner and its
real-data ablation never recover (0 and 1 of 5) where PPO recovers in 4 of 5?

Each run replays one shipped ``small`` run of ``data/runs/worldcloner/small`` (same spec, so the same episodes:
``record["prefix_episodes_identical"]`` checks it against the shard), cut at ``--post`` post-novelty steps, with
one more SB3 callback that records, at the end of every real rollout (1,536 real steps):

- the agent's mode (learning / frozen / adapting) and the learning rate and clip range it trains with;
- the policy's mean entropy over the rollout's states, and its action probabilities at episode starts;
- the critic's value at episode starts, and the mean advantage per action there;
- how the rollout's episodes ended: goal, lava (terminated without reward) or time-out (truncated);
- SB3's statistics of the update before it (approx. KL, clip fraction, entropy and value losses).

``--raw-advantages`` is a counterfactual, not the shipped agent: SB3 normalises the advantages of every minibatch
(``normalize_advantage=True``, the thesis's default); once every return is 0 that scales the critic's noise up to
a full-size policy gradient. With the flag, every update from the injection on takes the raw advantages (the
source phase is the shipped run's). Its runs are ``runs/AGENT-raw-advantages-sSEED``.

    PYTHONPATH=$PWD python data/pilots/worldcloner-lavahurts/diagnose.py AGENT SEED [--post STEPS]

writes ``runs/AGENT-sSEED.csv`` (one row per rollout) and ``runs/AGENT-sSEED.json`` (the record). One torch
thread. ``analyse.py`` summarises the finished runs.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from stable_baselines3.common.callbacks import BaseCallback

HERE = Path(__file__).resolve().parent
OUT = HERE / "runs"
SHIPPED = HERE.parents[1] / "runs" / "worldcloner" / "small"
ACTIONS = ("left", "right", "forward", "pickup", "drop", "toggle", "done")  # MiniGrid's Actions, in order


class RolloutDiagnostics(BaseCallback):
    """One row per real rollout of an SB3 PPO (or WorldClonerPPO): see the module docstring."""

    def __init__(self):
        super().__init__()
        self.raw_advantages_from = None  # env step from which PPO's updates take unnormalised advantages
        self.rows: list[dict] = []
        self._outcomes = dict.fromkeys(("goal", "lava", "timeout"), 0)

    def _on_step(self) -> bool:
        for i in np.flatnonzero(self.locals["dones"]):
            info = self.locals["infos"][i]
            if self.locals["rewards"][i] > 0:
                self._outcomes["goal"] += 1
            elif info.get("TimeLimit.truncated", False):
                self._outcomes["timeout"] += 1
            else:
                self._outcomes["lava"] += 1
        return True

    def _on_rollout_end(self) -> None:
        model = self.model
        buffer = getattr(model, "_real_buffer", model.rollout_buffer)  # the real columns, not a mixed buffer
        obs = torch.as_tensor(buffer.observations.reshape(-1, *buffer.obs_shape)).float()
        starts = buffer.episode_starts.reshape(-1).astype(bool)
        actions = buffer.actions.reshape(-1).astype(int)
        advantages = buffer.advantages.reshape(-1)
        with torch.no_grad():
            distribution = model.policy.get_distribution(obs)
            entropy = distribution.entropy().mean().item()
            start_probs = distribution.distribution.probs[torch.as_tensor(starts)].mean(0).numpy() \
                if starts.any() else np.full(len(ACTIONS), np.nan)
        stats = {k.split("/")[-1]: v for k, v in model.logger.name_to_value.items() if k.startswith("train/")}
        row = {"env_step": int(model.num_timesteps),
               "mode": ("adapting" if getattr(model, "imagining", False) else "learning")
               if getattr(model, "learning", True) else "frozen",
               "lr": float(model.policy.optimizer.param_groups[0]["lr"]), "entropy": entropy,
               "value_at_start": float(buffer.values.reshape(-1)[starts].mean()) if starts.any() else np.nan,
               "value_mean": float(buffer.values.mean()), "return_mean": float(buffer.returns.mean()),
               **self._outcomes,
               **{f"p_start_{a}": float(p) for a, p in zip(ACTIONS, start_probs)},
               **{f"adv_start_{a}": float(advantages[starts & (actions == k)].mean())
                  if (starts & (actions == k)).any() else np.nan for k, a in enumerate(ACTIONS)},
               **{f"update_{k}": float(v) for k, v in stats.items()}}
        self.rows.append(row)
        self._outcomes = dict.fromkeys(self._outcomes, 0)
        if self.raw_advantages_from is not None and model.num_timesteps >= self.raw_advantages_from:
            model.normalize_advantage = False  # the update after this rollout, and every later one


def shipped_spec(agent: str, seed: int, post_steps: int):
    from otta_lib.experiments.presets import sweep

    # seeds= re-seeds the preset's template, so seeds past the shipped five are the same run with another seed
    spec, = sweep("worldcloner", "small", seeds=[seed], agents=[agent], envs=["LavaHurts"])
    return replace(spec, post_steps=post_steps)


def main() -> None:
    from otta_lib.agents import base, get_family
    from otta_lib.experiments import storage
    from otta_lib.experiments.recording import EpisodeRecorder

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("agent", choices=("ppo", "worldcloner-real", "worldcloner"))
    parser.add_argument("seed", type=int)
    parser.add_argument("--post", type=int, default=500_000, help="post-novelty env steps (default 500,000, the shipped runs')")
    parser.add_argument("--raw-advantages", action="store_true",
                        help="a counterfactual: PPO without SB3's per-minibatch advantage normalisation")
    args = parser.parse_args()
    torch.set_num_threads(1)
    spec = shipped_spec(args.agent, args.seed, args.post)
    family, config = get_family(spec.agent), spec.agent_config()
    agent = family.build(spec, config)
    diagnostics = RolloutDiagnostics()
    if args.raw_advantages:
        diagnostics.raw_advantages_from = spec.pre_steps
    agent.callbacks.append(diagnostics)
    recorder = EpisodeRecorder(spec, agent, family.make_eval_env(spec, config), progress=False)
    start, cpu = time.perf_counter(), time.process_time()
    try:
        agent.learn(spec.total_steps, recorder)
    finally:
        recorder.close()
        base.close(agent)
    table = base.finish(agent, recorder.table())
    ours = table[~table["eval"].astype(bool)].reset_index(drop=True)
    path = SHIPPED / f"LavaHurts-LavaShortcutMaze-6x6-{args.agent}-seed{args.seed}.parquet"
    shipped = pd.read_parquet(path) if path.exists() else ours.iloc[:0]  # seeds 5-9 have no shipped run
    shipped = shipped[~shipped["eval"].astype(bool)].reset_index(drop=True)
    n = min(len(ours), len(shipped))
    same = (ours["ret"].to_numpy()[:n] == shipped["ret"].to_numpy()[:n]) & \
        (ours["length"].to_numpy()[:n] == shipped["length"].to_numpy()[:n])
    OUT.mkdir(parents=True, exist_ok=True)
    name = f"{args.agent}{'-raw-advantages' if args.raw_advantages else ''}-s{args.seed}"
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=HERE).stdout.strip()
    record = {"run": name, "spec": spec.as_dict(), "raw_advantages_from": diagnostics.raw_advantages_from, "commit": head, "cpu_s": time.process_time() - cpu,
              "wall_s": time.perf_counter() - start, "episodes": int(len(ours)),
              "prefix_episodes_identical": int(n if same.all() else np.argmin(same)), "prefix_episodes": int(n),
              "cpu": storage.cpu_model(),
              "detections": table.attrs.get("detections", []), "modes": table.attrs.get("modes")}
    for suffix, write in ((".csv", lambda p: pd.DataFrame(diagnostics.rows).to_csv(p, index=False)),
                          (".json", lambda p: p.write_text(json.dumps(record, indent=2, default=str)))):
        tmp = OUT / f"{name}{suffix}.tmp{os.getpid()}"
        write(tmp)
        os.replace(tmp, OUT / f"{name}{suffix}")
    print(f"{name}: {record['episodes']} episodes, {record['prefix_episodes_identical']} of {n} identical to the "
          f"shipped run, {record['cpu_s']:.0f} CPU-s")


if __name__ == "__main__":
    main()
