"""Exploration overhead: env steps/s of PPO + each method relative to plain PPO, measured in the same run.

Every agent trains on the same env (NovGrid DoorKeyChange-6x6 at the ``small`` preset's 4 envs × 512 steps per
rollout, and the dm_control cartpole pole-length task) for the same number of steps, one torch thread. Repeats
go round-robin over the agents, so machine noise hits all of them alike; each agent's time is process CPU time,
and its reported ratio is the median over repeats of (PPO's time / its time) within the repeat.

Targets (issue 4): NoisyNets and RE3 ≥ 0.85× PPO; the methods that train a model ≥ 0.5×.
"""

from __future__ import annotations

import resource
import time

import numpy as np
import torch

from otta_lib.agents import get_family
from otta_lib.agents.exploration import agent_names, get_method
from otta_lib.bench import write_result
from otta_lib.experiments.spec import RunSpec

LIGHT_TARGET = 0.85      # NoisyNets, RE3: no model to train
MODEL_TARGET = 0.5       # methods that train a network


def target(agent: str) -> float:
    return LIGHT_TARGET if agent in ("noisynets", "re3") else MODEL_TARGET if agent != "ppo" else 1.0


def _spec(task: str, agent: str, steps: int) -> RunSpec:
    if task == "novgrid":
        return RunSpec("exploration", "DoorKeyChange", 6, steps, steps, agent=agent, n_envs=4,
                       agent_kwargs={"n_steps": 512})
    return RunSpec("exploration", "CartpolePoleLengthIncrease", None, steps, steps, agent=agent, n_envs=4,
                   agent_kwargs={"n_steps": 512})


def _steps_per_second(spec: RunSpec, steps: int) -> float:
    built = get_family(spec.agent).build(spec, spec.agent_config())
    start = time.process_time()
    built.model.learn(total_timesteps=steps)
    elapsed = time.process_time() - start
    built.close()
    return steps / elapsed


def main(steps: int = 8192, repeats: int = 3, out: str = "data/bench/exploration.json", progress: bool = True,
         tasks=("novgrid", "cartpole")) -> int:
    torch.set_num_threads(1)
    agents = agent_names()
    result = {"benchmark": "env steps/s of PPO + each exploration method relative to plain PPO, same run",
              "steps": steps, "repeats": repeats, "timer": "process CPU time, 1 torch thread",
              "targets": {a: target(a) for a in agents}, "tasks": {}}
    from tqdm.auto import tqdm
    bar = tqdm(total=len(tasks) * repeats * len(agents), desc="bench exploration", disable=not progress)
    for task in tasks:
        rates = {a: [] for a in agents}
        for _ in range(repeats):
            for agent in agents:
                rates[agent].append(_steps_per_second(_spec(task, agent, steps), steps))
                bar.update()
        ppo = np.array(rates["ppo"])
        rows = {}
        for agent in agents:
            ratio = float(np.median(np.array(rates[agent]) / ppo))
            rows[agent] = {"label": get_method(agent).label, "steps_per_s": [float(v) for v in rates[agent]],
                           "median_ratio_to_ppo": ratio, "target": target(agent), "meets_target": ratio >= target(agent)}
        result["tasks"][task] = {"env": _spec(task, "ppo", steps).env_id, "n_envs": 4, "agents": rows}
    bar.close()
    # one process trains every agent in turn, so this is the largest footprint of any of them (Linux: KiB)
    result["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    write_result(out, result)
    for task, block in result["tasks"].items():
        print(f"{task} ({block['env']}):")
        for agent, row in block["agents"].items():
            flag = "ok" if row["meets_target"] else "MISSED"
            print(f"  {row['label']:>11}: {np.median(row['steps_per_s']):7.0f} steps/s, "
                  f"{row['median_ratio_to_ppo']:.2f}x PPO (target >= {row['target']}) {flag}")
    print(f"peak resident memory of the benchmark process: {result['peak_rss_mib']:.0f} MiB; written to {out}")
    return 0
