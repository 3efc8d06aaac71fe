"""Pilot: does DreamerV2 at the small preset's train ratio (8) learn chapter 6's LavaProof source task
(LavaShortcutMaze-6x6) when its learning rates are scaled for a short run, and with which discount?
Source phase only (post_steps=1), seed 0, 3 sub-envs, no evaluation.

Run from the repository root at commit 80a66b9 (Dreamer code as 342b64b); the rates and γ are set explicitly, so
later commits with the same Dreamer code give the same tables:
`PYTHONPATH=$PWD python data/pilots/dreamer-lavaproof-source/lr_gamma.py 200000 LR_FACTOR 0 OUT.parquet [GAMMA]`
(LR_FACTOR scales V2's Atari rates 2e-4 / 4e-5 / 1e-4; the files here are `dreamerv2-LavaProof-r8-lr*_s0.parquet`).
Each took about 600 CPU-s. Training episodes, by 20k env steps (share of episodes that reached the goal):

| rates | γ     | 0-20k | 40-60k | 60-80k | 80-100k | 100-120k | 140-160k | 180-200k | what it did                        |
|------:|------:|------:|-------:|-------:|--------:|---------:|---------:|---------:|------------------------------------|
| x1    | 0.999 |  (the sweep's full run: return 0.000-0.006 per 50k for all 300k source steps)   | never reaches the goal          |
| x3    | 0.999 |  0.01 |   0.00 |   0.00 |    0.00 |     0.00 |     0.00 |     0.05 | avoids the lava, times out         |
| x10   | 0.999 |  0.04 |   0.02 |   0.58 |    0.77 |     0.13 |     0.00 |     0.00 | finds the goal, then collapses     |
| x10   | 0.99  |  0.03 |   0.01 |   0.86 |    0.99 |     1.00 |     1.00 |     1.00 | converges to 0.970 by 100k, stays  |
| x1    | 0.99  |  0.02 |   0.00 |   0.00 |    0.00 |     0.00 |     0.00 |     0.00 | never reaches the goal             |

(x10, γ 0.99: mean return 0.777, 0.954, 0.967, 0.969, 0.970 over 60-160k, the old path's 0.970, which PPO reaches
in about 50k. x1, γ 0.99: 0.000 from 40k on.) Also here: the sweep's own seed-0 LavaProof run at the published
rates (`dreamerv2-LavaProof-r8-published-full-run-s0.parquet`: no source learning in 300k steps, first goals again
after ~500k) and 480k steps of its DoorKeyChange seed-0 run (`dreamerv2-DoorKeyChange-r8-published-480k-s0.parquet`:
2-12% of episodes reach the goal, where PPO is near 0.9 by then; stopped when the preset changed).

So the small preset takes rates x10 and γ = 0.99 for DreamerV2 on NovGrid (`config.V2_SMALL_ATARI`). One seed, one
task: the chapter-6 sweep is the test on the others.

DreamerV3 small, same task and budget (`AGENT=dreamerv3`; LR_FACTOR scales V3's 1e-4 / 3e-5 / 3e-5; γ 0.997;
`dreamerv3-LavaProof-r8-lr*_s0.parquet`, about 930 CPU-s each), share of episodes reaching the goal:

| rates | γ     | 0-20k | 40-60k | 60-80k | 80-100k | 100-120k | 140-160k | 180-200k | what it did                        |
|------:|------:|------:|-------:|-------:|--------:|---------:|---------:|---------:|------------------------------------|
| x1    | 0.997 |  0.02 |   0.02 |   0.01 |    0.01 |     0.00 |     0.01 |     0.02 | never learns the goal              |
| x10   | 0.997 |  0.02 |   0.73 |   1.00 |    1.00 |     1.00 |     1.00 |     1.00 | converges to 0.966-0.969 by 60k    |

V3 needs the rates but not the discount (its returns are normalised by their 5th-95th percentile range, V2's are
not). No V3 preset uses this yet: nothing trains DreamerV3 at small scale today, and a DMC pilot should come first.
"""
import os
import sys
import time
from dataclasses import replace

from otta_lib.agents.dreamer.config import DreamerConfig
from otta_lib.experiments.presets import worldcloner_sweep
from otta_lib.experiments.runner import train

steps, factor, seed, out = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
agent = os.environ.get("AGENT", "dreamerv2")
# the version's published rates and γ (V2: its Atari column, as the small preset had them before the pilot)
published = DreamerConfig.v2("paper", "atari") if agent == "dreamerv2" else DreamerConfig.v3("paper")
spec = next(s for s in worldcloner_sweep("small")
            if s.novelty == "LavaProof" and s.agent == "dreamerv2" and s.seed == seed)
kwargs = {**spec.agent_kwargs, "wm_lr": published.wm_lr * factor, "actor_lr": published.actor_lr * factor,
          "critic_lr": published.critic_lr * factor,
          "gamma": float(sys.argv[5]) if len(sys.argv) > 5 else published.gamma}
spec = replace(spec, agent=agent, pre_steps=steps, post_steps=1, eval_every=10**9, agent_kwargs=kwargs)
start, cpu = time.perf_counter(), time.process_time()
table = train(spec, progress=False)
table.to_parquet(out)
training = table[~table["eval"].astype(bool)].assign(bin=lambda t: t["env_step"] // 20_000 * 20)
print(kwargs, f"wall {time.perf_counter() - start:.0f}s cpu {time.process_time() - cpu:.0f}s")
print(training.groupby("bin").agg(ret=("ret", "mean"), success=("ret", lambda r: (r > 0).mean()),
                                  episodes=("ret", "size"), updates=("policy_updates", "max")))
