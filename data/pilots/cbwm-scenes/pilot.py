"""Pilot for chapter 7's ``small`` budgets (issue 37 §4): does the pixel DreamerV3 of the protocol learn its scene
tasks, and in how many env steps?

``otta_lib.experiments.cbwm.SMALL_NOTE`` gives each online phase 10k env steps and says that whether a pixel
Dreamer learns these scenes in that is not known. Each run here trains the protocol's own ``dreamerv3`` variant
(``cbwm.phase_spec`` / ``cbwm.build_agent``: 56x56 RGB views, DreamerV3 ``small``, 4 sub-envs) on one task **from
scratch** -- no pre-trained world model, the harder case: M0 can only shorten it -- up to ``BUDGET`` env steps:

- ``T1``: SpatialScene, the source scene of both small task pairs;
- ``T2-blocked``: SpatialSceneBlocked's target task (the cabinet blocks the direct path);
- ``T2-cookies``: SpatialSceneCookies's target task (the target is a purple key in the ball's cell).

The bar is 95% of the scripted expert's mean return on the same task (:func:`expert_return`, 50 episodes, the
protocol's ``expert_action``). A run *reaches* it at the first env step where the mean of its last ``WINDOW``
training episodes is at or above it, then goes on for a quarter of that many steps more (at least 5,000) to show
whether it holds, and stops there or at the budget. It writes one finished shard ``runs/TASK-sSEED.parquet`` with a
``.json`` record (commit, config, CPU and wall seconds, the bar, when it reached it); finished runs are skipped.

    PYTHONPATH=$PWD python data/pilots/cbwm-scenes/pilot.py [QUEUE]
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
OUT = HERE / "runs"
BUDGET = 60_000
WINDOW = 50
# task -> (the scene novelty whose phase it is, the protocol's phase: source plays T1, adapt plays T2)
TASKS = {"T1": ("SpatialSceneBlocked", "source"), "T2-blocked": ("SpatialSceneBlocked", "adapt"),
         "T2-cookies": ("SpatialSceneCookies", "adapt")}
QUEUES = {"main": [(t, s) for s in (0, 1, 2) for t in TASKS]}


def task_spec(task: str, seed: int):
    from otta_lib.experiments import cbwm

    novelty, phase = TASKS[task]
    spec = cbwm.phase_spec(cbwm.protocol("small"), "dreamerv3", seed, novelty, phase)
    return replace(spec, pre_steps=BUDGET, post_steps=BUDGET), cbwm.PHASE_TASK[phase]


def expert_return(task: str, episodes: int = 50, seed: int = 10_000) -> float:
    """The scripted expert's mean return on ``task``, played through the same novelty env the agent learns in."""
    from minigrid.wrappers import ImgObsWrapper

    from otta_lib.agents import envs
    from otta_lib.experiments import cbwm
    from otta_lib.novgrid import make_novgrid_sb3_vec_env

    spec, which = task_spec(task, seed)
    point = {"injection_step": cbwm._NEVER} if which == 0 else {"injection_episode": 0}
    venv = make_novgrid_sb3_vec_env(spec.novelty, 1, spec.env, spec.size, wrappers=(ImgObsWrapper,), **point,
                                    **envs.env_kwargs(spec))
    venv.seed(seed)
    venv.reset()
    returns, total = [], 0.0
    while len(returns) < episodes:
        action = cbwm.expert_action(venv.envs[0].unwrapped)
        if action is None:
            raise RuntimeError(f"the expert has no plan on {task}")
        _, reward, done, _ = venv.step(np.array([action]))
        total += float(reward[0])
        if done[0]:
            returns.append(total)
            total = 0.0
    venv.close()
    return float(np.mean(returns))


def commit() -> str:
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=HERE).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "otta_lib"], capture_output=True, text=True,
                           cwd=HERE).stdout.strip()
    return head + ("+dirty" if dirty else "")


def train_one(task: str, seed: int, bar: float, made_at: str):
    from otta_lib.agents.dreamer.family import with_diagnostics
    from otta_lib.experiments import cbwm
    from otta_lib.experiments.recording import BarWatch, EpisodeRecorder, StopTraining

    torch.set_num_threads(1)
    spec, which = task_spec(task, seed)
    agent, eval_env = cbwm.build_agent(spec, which)
    watch = BarWatch(bar, WINDOW, hold=lambda reached: max(5_000, reached // 4))
    recorder = EpisodeRecorder(spec, agent, eval_env, progress=False, stop_when=watch)
    start, cpu = time.perf_counter(), time.process_time()
    stopped = "budget"
    try:
        agent.learn(BUDGET, recorder)
    except StopTraining:
        stopped = "held"
    finally:
        recorder.close()
    table = with_diagnostics(recorder.table(), agent.diagnostics)
    agent.close()
    eval_env.close()
    training = table[~table["eval"].astype(bool)]
    record = {"task": task, "seed": seed, "novelty": spec.novelty, "plays": "T2" if which else "T1",
              "bar": bar, "window": WINDOW, "budget": BUDGET, "reached_step": watch.reached_step, "stopped": stopped,
              "env_steps": int(agent.env_steps), "world_model_updates": int(agent.wm_updates),
              "cpu_s": time.process_time() - cpu, "wall_s": time.perf_counter() - start,
              "final_mean": float(training["ret"].tail(WINDOW).mean()) if len(training) else float("nan"),
              "episodes": int(len(training)), "commit": made_at,
              "config": json.loads(json.dumps(spec.agent_config().dreamer.as_dict(), default=repr))}
    return table, record


def main(queue: str = "main") -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for stale in OUT.glob("*.tmp*"):
        stale.unlink()
    made_at = commit()
    bars = {}
    for task, seed in QUEUES[queue]:
        name = f"{task}-s{seed}"
        if (OUT / f"{name}.json").exists():
            continue
        if task not in bars:
            bars[task] = 0.95 * expert_return(task)
        print(f"[{time.strftime('%H:%M:%S')}] {name} (bar {bars[task]:.3f}) ...", flush=True)
        table, record = train_one(task, seed, bars[task], made_at)
        tmp = OUT / f"{name}.parquet.tmp{os.getpid()}"
        table.to_parquet(tmp)
        os.replace(tmp, OUT / f"{name}.parquet")
        tmp = OUT / f"{name}.json.tmp{os.getpid()}"
        tmp.write_text(json.dumps(record, indent=2, sort_keys=True))
        os.replace(tmp, OUT / f"{name}.json")
        print(f"[{time.strftime('%H:%M:%S')}] {name}: reached {record['reached_step']}, stopped {record['stopped']} "
              f"at {record['env_steps']}, final {record['final_mean']:.3f}, {record['cpu_s']:.0f} CPU-s", flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:])
