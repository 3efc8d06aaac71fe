"""Pilot: does Dreamer learn chapter 6's LavaProof source task (LavaShortcutMaze-6x6) at the ``small`` model size,
and how many updates does it take?  Source phase only (post_steps=1), seed 0, 3 sub-envs, evaluation every 10k.

Run from the repository root at commit 341c997 (Dreamer code as a99330d):
`AGENT=dreamerv2 PYTHONPATH=$PWD python data/pilots/dreamer-lavaproof-source/pilot.py LavaProof STEPS RATIO 0`
(it writes `AGENT-LavaProof-rRATIO-s0.parquet`, the episode table, next to this file).

Results (training episodes; every evaluation in every pilot returned 0). PPO converges here in about 50k steps,
about 8k minibatch updates:

| agent     | steps | train ratio | actor updates | CPU-s | training return                                    |
|-----------|------:|------------:|--------------:|------:|----------------------------------------------------|
| dreamerv2 |  100k |           8 |         1,530 |   360 | 0.007 in the first 10k, then 0 (episodes time out) |
| dreamerv2 |   60k |          32 |         3,600 |   767 | 0.000-0.022 per 10k                                 |
| dreamerv3 |   60k |          32 |         3,620 |   977 | 0.000-0.011 per 10k (episodes end in the lava)      |
| dreamerv2 |   20k |         256 |         8,820 | 1,589 | 0.56 over 10k-20k (successes of 47-54 steps by 13k), |
|           |       |             |               |       | then 0 from 17k (the last 11 episodes time out)      |

So Dreamer at this size can find the goal once it has made ~5k updates, and does not in 1.5k-3.6k; at the small
preset's train ratio 8 it makes 12.5k updates in a whole 800k-step run (4.7k in LavaProof's 300k source phase).
"""
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

from otta_lib.experiments.presets import worldcloner_sweep
from otta_lib.experiments.runner import train

novelty, pre, ratio, seed = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
agent = os.environ.get("AGENT", "dreamerv2")
spec = next(s for s in worldcloner_sweep("small")
            if s.novelty == novelty and s.agent == "dreamerv2" and s.seed == seed)
spec = replace(spec, agent=agent, pre_steps=pre, post_steps=1, eval_every=10_000,
               agent_kwargs={**spec.agent_kwargs, "train_ratio": ratio})
start, cpu = time.perf_counter(), time.process_time()
table = train(spec, progress=False)
table.to_parquet(Path(__file__).parent / f"{agent}-{novelty}-r{ratio:g}-s{seed}.parquet")
training = table[~table["eval"].astype(bool)].assign(bin=lambda t: t["env_step"] // 10_000)
print(f"wall {time.perf_counter() - start:.0f}s cpu {time.process_time() - cpu:.0f}s")
print(training.groupby("bin").agg(ret=("ret", "mean"), episodes=("ret", "size"), updates=("policy_updates", "max")))
