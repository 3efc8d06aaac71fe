"""Pilot for chapter 6's DoorKeyChange budget (issue 34, section 3): when has PPO converged on DoorKey-6x6?

The thesis injects DoorKeyChange "well after all agents had converged"; at ``small`` (500k source steps, 3 sub-envs)
that held for 2 of 5 PPO runs and 1 of 5 WorldCloner runs, while chapter 3's PPO (4 sub-envs, the same grid, budget
and 512-step rollouts) converged in 5 of 5. This pilot trains chapter 3's PPO configuration (``sweep("novgrid",
"small")``: 4 sub-envs, ``n_steps`` 512, the thesis's PPO hyper-parameters) on the source task alone, for up to
``BUDGET`` env steps, and records when each seed reaches the bar -- the mean of its last 100 training episodes at
or above 0.9079, 95% of the best converged PPO return on this task (data/pilots/dreamer-small's bar) -- and whether
it holds it for another ``HOLD`` steps (it then stops early). One finished shard per seed,
``runs/sSEED.parquet`` (the episode table) with ``runs/sSEED.json`` beside it; finished seeds are skipped.

    PYTHONPATH=$PWD python data/pilots/ppo-doorkey-budget/pilot.py [SEED ...]    # default: seeds 0-9

One torch thread.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE / "runs"
BUDGET = 1_200_000
BAR, WINDOW, HOLD = 0.9079, 100, 100_000


def source_spec(seed: int):
    from otta_lib.experiments.presets import sweep

    spec, = sweep("novgrid", "small", seeds=[seed])
    return replace(spec, pre_steps=BUDGET, post_steps=1, eval_every=10**9)


def train_one(seed: int) -> tuple:
    from otta_lib.experiments import runner
    from otta_lib.experiments.recording import BarWatch

    spec = source_spec(seed)
    watch = BarWatch(BAR, WINDOW, HOLD)
    start, cpu = time.perf_counter(), time.process_time()
    table = runner.train(spec, progress=False, stop_when=watch)
    stopped = "held" if table.attrs["stopped_early"] else "budget"
    training = table[~table["eval"].astype(bool)]
    rets = training["ret"].to_numpy()
    held = watch.reached_step is not None and bool(
        (training.loc[training["env_step"] >= watch.reached_step, "ret"].rolling(WINDOW).mean().dropna() >= 0.8).all())
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=HERE).stdout.strip()
    record = {"seed": seed, "env_id": spec.env_id, "n_envs": spec.n_envs, "agent_kwargs": spec.agent_kwargs,
              "budget": BUDGET, "bar": BAR, "window": WINDOW, "hold": HOLD, "reached_step": watch.reached_step,
              "held_above_0.8": held, "stopped": stopped, "env_steps": int(training["env_step"].max()),
              "final_mean": float(rets[-WINDOW:].mean()), "cpu_s": time.process_time() - cpu,
              "wall_s": time.perf_counter() - start, "commit": head}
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
        print(f"[{time.strftime('%H:%M:%S')}] seed {seed}: reached {record['reached_step']}, stopped "
              f"{record['stopped']} at {record['env_steps']}, final {record['final_mean']:.3f}, "
              f"{record['cpu_s']:.0f} CPU-s", flush=True)


if __name__ == "__main__":
    main([int(s) for s in sys.argv[1:]] or range(10))
