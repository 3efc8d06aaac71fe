"""Pilot for DreamerV3's ``small`` preset (issue 33): which candidate learns the later chapters' source tasks?

Each candidate is a set of overrides of ``DreamerConfig.v3("small")`` at the time of the commit that made its
runs. Each run trains DreamerV3 on one source task for one seed (no novelty: the whole budget is the source
phase) through the runner's own spec and recorder, so its episode table is a run table like any other, and writes
one finished shard ``runs/CANDIDATE-TASK-sSEED.parquet`` with a ``.json`` record beside it (commit, the resolved
config, CPU and wall seconds, when it reached the bar). Finished runs are skipped, so the queue resumes where it
stopped; a killed run leaves nothing behind but a ``.tmp`` file, removed on the next start.

The bar is the issue's goal: 95% of PPO's converged return on the same task (:data:`BARS`, from the shipped PPO
runs by ``analyse.py``). A run *reaches* it at the first env step where the mean of its last ``window`` training
episodes is at or above it; it then goes on for a quarter of that many steps more (at least 10,000) to show whether
it holds, and stops early there, or at the task's budget.

    PYTHONPATH=$PWD python data/pilots/dreamer-small/pilot.py [QUEUE]     # QUEUE: a name in QUEUES

One torch thread, one core per process.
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

# Learning rates x10 of the paper's (1e-4 / 3e-5 / 3e-5): V3's rates are tuned for 1e5-1e6+ updates where a
# small run makes ~1e4 (issue 33: at x1 and ratio 8 DoorKey-5x5 stays random for 100k steps).
RATES_X10 = dict(wm_lr=1e-3, actor_lr=3e-4, critic_lr=3e-4)
CANDIDATES = {
    "lr10-r32": dict(RATES_X10, train_ratio=32.0),
    "lr10-r16": dict(RATES_X10, train_ratio=16.0),
    "lr3-r32": dict(wm_lr=3e-4, actor_lr=1e-4, critic_lr=1e-4, train_ratio=32.0),
    # the preset as it was: the paper's rates at ratio 8 (the reference failure); explicit since v3("small")
    # took lr10-r32's values
    "paper-r8": dict(wm_lr=1e-4, actor_lr=3e-5, critic_lr=3e-5, train_ratio=8.0),
    # cartpole balance is still rising at 120k on lr10-r32 (2 of 2 seeds): does twice the replay per env step buy
    # the env steps back, at about twice the CPU per env step?
    "lr10-r64": dict(RATES_X10, train_ratio=64.0),
    # Chapter 6's DreamerV2 column (issue 33, item 4): V2's own small preset (its rates x10, gamma 0.95, ratio 4;
    # config.V2_SMALL_ATARI) never learnt DoorKey-6x6 in 800k steps (5 of 5 seeds at return <= 0.07). Does V3's
    # lesson -- four to eight times the replay per env step -- carry over to V2?
    "v2-r32": dict(train_ratio=32.0),
}
# The agent each candidate is a preset of; every other candidate is DreamerV3's.
CANDIDATE_AGENTS = {"v2-r32": "dreamerv2"}

# task -> (chapter sweep, novelty, env budget in env steps, window in episodes). PPO's median steps to the bar
# over its 5 shipped small runs (analyse.py): LavaShortcutMaze-6x6 42k (one seed never), DoorKey-6x6 358k
# (chapter 3's runs, 4 envs; of chapter 6's, 3 envs, only 2 of 5 reach it in 500k), cartpole balance 164k. The goal
# is half of that; the budget is about half (DoorKey) or a little more (lava, cartpole), to see the curve go on.
TASKS = {
    "lava": ("worldcloner", "LavaProof", 60_000, 100),
    "doorkey": ("worldcloner", "DoorKeyChange", 180_000, 100),
    "cartpole": ("exploration", "CartpoleBalancePoleLengthIncrease", 120_000, 6),
}
# 95% of what PPO converges to on the source task: the best of its 5 shipped small runs' last-window means
# (lava 0.970, DoorKey 0.9556, cartpole 998.5; analyse.py). Not their mean: 3 of chapter 6's 5 DoorKey PPO runs
# had not converged at 500k, and one LavaProof PPO run never learnt the task.
BARS = {"lava": 0.9215, "doorkey": 0.9079, "cartpole": 948.6}

QUEUES = {
    # the starting candidate on every task, 3 seeds, cheapest task first; then 2 more seeds; then the others
    "main": ([("lr10-r32", t, s) for s in (0, 1, 2) for t in ("lava", "doorkey", "cartpole")]
             + [("lr10-r32", t, s) for s in (3, 4) for t in ("lava", "doorkey", "cartpole")]
             + [("lr10-r16", t, s) for s in (0, 1, 2) for t in ("lava", "doorkey", "cartpole")]
             + [("lr3-r32", t, s) for s in (0, 1, 2) for t in ("lava", "doorkey")]
             + [("paper-r8", "lava", 0)]),
}
# A second worker on the other core: the first candidate's seeds 1 and 2 from the far end, so the two meet rather
# than collide (each also skips a run another live worker has claimed).
QUEUES["main-backward"] = QUEUES["main"][:9][::-1]
# One worker beside the test suite (session of 2026-12-24): the starting candidate's cheap and DoorKey seeds first
# (cartpole's third seed at ratio 32 adds little beside 2 of 2 misses), then the ratio-64 cartpole question.
QUEUES["grid-first"] = ([("lr10-r32", "lava", 2), ("lr10-r32", "doorkey", 1), ("lr10-r32", "doorkey", 2),
                         ("lr10-r32", "lava", 3), ("lr10-r32", "lava", 4), ("lr10-r64", "cartpole", 0)]
                        + QUEUES["main"])
# Session of 2026-12-24 (second): DoorKey's seeds 3 and 4 (chapters 5 and 6 run on DoorKey), then ratio 64 on cartpole.
QUEUES["doorkey-then-cartpole"] = ([("lr10-r32", "doorkey", 3), ("lr10-r32", "doorkey", 4),
                                    ("lr10-r64", "cartpole", 0)] + QUEUES["main"])

# Session of 2026-12-25: DreamerV2 at ratio 32 on the two grids of chapter 6 (lava first: cheapest), then DoorKey's
# fifth V3 seed.
QUEUES["v2-then-doorkey"] = ([("v2-r32", "lava", 0), ("v2-r32", "doorkey", 0), ("v2-r32", "lava", 1),
                              ("lr10-r32", "doorkey", 4), ("v2-r32", "doorkey", 1)] + QUEUES["main"])
# Session of 2026-12-25 (third): the ratio-64 cartpole question alone (chapter 5's dm_control novelty waits on it).
QUEUES["cartpole-r64"] = [("lr10-r64", "cartpole", s) for s in (0, 1, 2)]
# Session of 2026-12-25 (fourth): does half the replay (ratio 16) learn the grids in as few env steps? At ratio 32 an
# update is ~29 CPU-min per 100k env steps on DoorKey, which makes chapters 5 and 6's Dreamer runs ~2 h each; if
# ratio 16 learns as fast, those sweeps cost half. Lava first (a quick answer), then DoorKey.
QUEUES["r16-grids"] = [("lr10-r16", t, s) for t in ("lava", "doorkey") for s in (0, 1, 2)]


def run_id(candidate: str, task: str, seed: int) -> str:
    return f"{candidate}-{task}-s{seed}"


def source_spec(candidate: str, task: str, seed: int):
    from otta_lib.experiments.presets import sweep

    experiment, novelty, budget, _ = TASKS[task]
    base = next(s for s in sweep(experiment, "small") if s.novelty == novelty and s.agent == "ppo" and s.seed == seed)
    return replace(base, agent=CANDIDATE_AGENTS.get(candidate, "dreamerv3"), pre_steps=budget, post_steps=1, eval_every=10**9,
                   agent_kwargs={"preset": "small", **CANDIDATES[candidate]})


def commit() -> str:
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=HERE).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "otta_lib"], capture_output=True, text=True,
                           cwd=HERE).stdout.strip()
    return head + ("+dirty" if dirty else "")


def train_one(candidate: str, task: str, seed: int, made_at: str, progress: bool = False) -> dict:
    from otta_lib.experiments import runner
    from otta_lib.experiments.recording import BarWatch

    spec = source_spec(candidate, task, seed)
    _, _, budget, window = TASKS[task]
    bar = BARS[task]
    watch = BarWatch(bar, window, hold=lambda reached: max(10_000, reached // 4))
    start, cpu = time.perf_counter(), time.process_time()
    table = runner.train(spec, progress, stop_when=watch)
    stopped = "held" if table.attrs["stopped_early"] else "budget"
    training = table[~table["eval"].astype(bool)]
    record = {"run_id": run_id(candidate, task, seed), "candidate": candidate, "task": task, "seed": seed,
              "env_id": spec.env_id, "overrides": CANDIDATES[candidate], "bar": bar, "window": window,
              "budget": budget, "reached_step": watch.reached_step, "stopped": stopped,
              "env_steps": int(training["env_step"].max()) if len(training) else 0,
              "world_model_updates": int(table["world_model_updates"].max()),
              "cpu_s": time.process_time() - cpu, "wall_s": time.perf_counter() - start,
              "final_mean": float(training["ret"].tail(window).mean()), "commit": made_at,
              "config": json.loads(json.dumps(spec.agent_config().dreamer.as_dict(), default=repr))}
    return table, record


def claim(name: str) -> bool:
    """Take run ``name`` for this process (a ``.claim`` file holding its pid), unless a live process holds it."""
    path = OUT / f"{name}.claim"
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        try:
            os.kill(int(path.read_text() or 0), 0)
            return False                      # its holder is alive
        except (ProcessLookupError, ValueError):
            path.unlink(missing_ok=True)      # a dead holder's: take it over
            return claim(name)
    with os.fdopen(fd, "w") as f:
        f.write(str(os.getpid()))
    return True


def main(queue: str = "main") -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for stale in OUT.glob("*.tmp*"):
        stale.unlink()
    made_at = commit()   # the code this process imported, not whatever the checkout holds when a run ends
    for candidate, task, seed in QUEUES[queue]:
        name = run_id(candidate, task, seed)
        if (OUT / f"{name}.json").exists() or not claim(name):
            continue
        print(f"[{time.strftime('%H:%M:%S')}] {name} ...", flush=True)
        try:
            table, record = train_one(candidate, task, seed, made_at)
        finally:
            (OUT / f"{name}.claim").unlink(missing_ok=True)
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
