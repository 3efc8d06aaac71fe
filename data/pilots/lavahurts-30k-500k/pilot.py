"""PPO pilot for chapter 6's LavaHurts budget: 30k steps before (lava safe, the shortcut is learned fast) and 500k after.

Run from the repository root at commit bf4bc3c: `PYTHONPATH=$PWD python data/pilots/lavahurts-30k-500k/pilot.py` (it writes
to /work/pilots; the three shards were copied here). Result: seeds 1 and 2 found the long path after ~250k and ~100k
post-novelty steps (return 0.97), seed 0 did not in 500k."""
from dataclasses import replace
from otta_lib.experiments.presets import sweep
from otta_lib.experiments.executors import run_sweep
specs = [s for s in sweep("worldcloner", "small") if s.agent == "ppo" and s.novelty == "LavaHurts" and s.seed in (0, 1, 2)]
specs = [replace(s, pre_steps=30_000, post_steps=500_000) for s in specs]
print(run_sweep(specs, "/work/pilots/lavahurts_30k_500k", progress=True))
