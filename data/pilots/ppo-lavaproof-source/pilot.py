"""Pilot for chapter 6's LavaProof source budget (issue 34, section 3): do the PPO seeds that never learnt
LavaShortcutMaze-6x6 in small's 300k source steps learn it with four times as many?

In the 10-seed rerun (``data/reruns/worldcloner/small``, branch rerun-small-ch6 at a1f814c) PPO learnt the source in
5 of 10 seeds (0, 1, 3, 4, 5: last-100 return 0.97 at the injection) and never in the other five (2, 6, 7, 8, 9:
0.0; one rewarded episode or none in 300k steps), the same seeds as WorldCloner, whose learning phase is PPO's.
This pilot trains exactly the rerun's PPO spec (``sweep("worldcloner", "small")``, LavaProof, seed S) on the
source alone for ``BUDGET`` env steps, evaluations as in the spec, and records when the mean of its last
``WINDOW`` training episodes first reaches ``BAR`` (95% of the old path's 0.97) and whether it holds it for
``HOLD`` more steps (it then stops early). Run it on the rerun's code::

    PYTHONPATH=/tmp/wt-ch6 python data/pilots/ppo-lavaproof-source/pilot.py [SEED ...]   # default 2 6 8

Its first 300k steps repeat the rerun's run of the same seed (same spec up to the injection step), which the
record checks (``matches_rerun_until``). One finished shard per seed, ``runs/sSEED.parquet`` with ``runs/sSEED.json``;
finished seeds are skipped. One torch thread.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections import deque
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import torch

HERE = Path(__file__).resolve().parent
OUT = HERE / "runs"
RERUN = HERE.parents[1] / "reruns" / "worldcloner" / "small"
BUDGET = 1_200_000
BAR, WINDOW, HOLD = 0.95 * 0.97, 100, 100_000


class Held(Exception):
    """Raised by the recorder once a run has reached the bar and held it for ``HOLD`` more steps."""


def source_spec(seed: int):
    from otta_lib.experiments.presets import sweep

    spec, = sweep("worldcloner", "small", seeds=[seed], agents=["ppo"], envs=["LavaProof"])
    return spec, replace(spec, pre_steps=BUDGET, post_steps=1)


def code_commit() -> str:
    import otta_lib

    return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                          cwd=Path(otta_lib.__file__).parent).stdout.strip()


def matches_rerun_until(table: pd.DataFrame, rerun_id: str, pre_steps: int) -> int | None:
    """The last env step up to which this run's training episodes equal the rerun's (return, length, step)."""
    path = RERUN / f"{rerun_id}.parquet"
    if not path.exists():
        return None
    cols = ["env_step", "ret", "length"]
    ours = table[~table["eval"].astype(bool)][cols].reset_index(drop=True)
    theirs = pd.read_parquet(path)
    theirs = theirs[~theirs["eval"].astype(bool) & (theirs["env_step"] < pre_steps)][cols].reset_index(drop=True)
    n = min(len(ours), len(theirs))
    same = (ours.iloc[:n].to_numpy() == theirs.iloc[:n].to_numpy()).all(axis=1)
    first_diff = int(np.argmin(same)) if not same.all() else n
    return int(ours["env_step"].iloc[first_diff - 1]) if first_diff else 0


def train_one(seed: int) -> tuple:
    from otta_lib.agents import base, get_family
    from otta_lib.experiments.recording import EpisodeRecorder

    rerun_spec, spec = source_spec(seed)
    torch.set_num_threads(1)
    family, config = get_family(spec.agent), spec.agent_config()
    agent = family.build(spec, config)
    recorder = EpisodeRecorder(spec, agent, family.make_eval_env(spec, config), progress=False)
    reached = {"step": None, "seen": 0}
    last = deque(maxlen=WINDOW)   # the last WINDOW training returns, each row read once (runs of ~10^5 episodes)
    record_step = recorder.step

    def step(env_step, rewards, dones, infos, phase):
        record_step(env_step, rewards, dones, infos, phase)
        last.extend(row["ret"] for row in recorder.rows[reached["seen"]:] if not row["eval"])
        reached["seen"] = len(recorder.rows)
        if reached["step"] is None and len(last) == WINDOW and np.mean(last) >= BAR:
            reached["step"] = int(env_step)
        if reached["step"] is not None and env_step >= reached["step"] + HOLD:
            raise Held

    recorder.step = step
    start, cpu = time.perf_counter(), time.process_time()
    stopped = "budget"
    try:
        agent.learn(spec.total_steps, recorder)
    except Held:
        stopped = "held"
    finally:
        recorder.close()
        base.close(agent)
    table = base.finish(agent, recorder.table())
    training = table[~table["eval"].astype(bool)]
    rets = training["ret"].to_numpy()
    rewarded = training.loc[training["ret"] > 0, "env_step"]
    record = {"seed": seed, "env_id": spec.env_id, "n_envs": spec.n_envs, "agent_kwargs": spec.agent_kwargs,
              "budget": BUDGET, "bar": BAR, "window": WINDOW, "hold": HOLD, "reached_step": reached["step"],
              "stopped": stopped, "env_steps": int(training["env_step"].max()), "episodes": int(len(training)),
              "rewarded_episodes": int(len(rewarded)),
              "last_rewarded_step": int(rewarded.max()) if len(rewarded) else None,
              "final_mean": float(rets[-WINDOW:].mean()),
              "final_mean_length": float(training["length"].tail(WINDOW).mean()),
              "matches_rerun_until": matches_rerun_until(table, rerun_spec.run_id, rerun_spec.pre_steps),
              "cpu_s": time.process_time() - cpu, "wall_s": time.perf_counter() - start, "code_commit": code_commit()}
    return table, record


def main(seeds) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for seed in seeds:
        name = f"s{seed}"
        if (OUT / f"{name}.json").exists():
            continue
        print(f"[{time.strftime('%H:%M:%S')}] seed {seed} ...", flush=True)
        table, record = train_one(seed)
        for suffix, write in ((".parquet", table.to_parquet),
                              (".json", lambda p: p.write_text(json.dumps(record, indent=2, sort_keys=True)))):
            tmp = OUT / f"{name}{suffix}.tmp{os.getpid()}"
            write(tmp)
            os.replace(tmp, OUT / f"{name}{suffix}")
        print(f"[{time.strftime('%H:%M:%S')}] seed {seed}: {json.dumps(record)}", flush=True)


if __name__ == "__main__":
    main([int(s) for s in sys.argv[1:]] or (2, 6, 8))
