"""Pilot: why does DreamerV2 at the small preset (config.V2_SMALL_ATARI) learn LavaProof's source task and then
collapse to time-outs? Trains the chapter-6 LavaProof DreamerV2 spec on its source task only (post_steps=1, no
evaluations) and, every EVERY updates, records what the agent believes on a replayed batch, without touching the
training streams (its own numpy and torch generators), so the episode table is the one the run gives anyway:

* ``reward_bias``: the reward head's mean prediction on replayed rows whose true reward is 0;
* ``bias_horizon``: reward_bias / (1 - γ), the value a never-ending episode gets from that bias alone;
* ``value_mean`` / ``value_max``: the target critic on the batch's posterior states (a true return is <= 0.97);
* ``entropy``: the actor's mean entropy on those states (ln 7 = 1.95 is uniform);
* ``rewarded_rows``: the share of replay rows with a reward (the goal transitions).

`PYTHONPATH=$PWD python data/pilots/dreamer-v2-collapse/diagnose.py STEPS SEED OUT_STEM [key=value ...]`
(key=value overrides a DreamerConfig field, e.g. gamma=0.95 wm_lr=6e-4). Writes OUT_STEM.episodes.parquet and
OUT_STEM.diagnostics.parquet and prints both by 20k env steps. EVERY=N (environment) probes every N updates.

Run at ac127ea, whose preset had γ = 0.99 (rates x10): `200000 1 v2small-LavaProof-s1-control` (at later commits
add gamma=0.99), `... -g95 gamma=0.95`, `... -wm3 wm_lr=6e-4`; about 930 s wall each, three at once beside two
chapter-4 sweeps on 2 cores. The control reproduces the sweep's own seed-1 run episode for episode (its
checkpoint's rows: 0.0066, 0, 0, 0, 0.896, 0.571, 0.020 per 20k), so the probes do not disturb training.
Means per 20k env steps (return of training episodes; value = target critic on replayed posterior states):

| run                  | 80-100k ret / value (max) | 100-120k       | 120-140k       | 160-180k       | 180-200k       |
|----------------------|---------------------------|----------------|----------------|----------------|----------------|
| control, γ 0.99      | 0.897 / 0.29 (0.45)       | 0.571 / 0.82 (1.12) | 0.020 / 1.22 (1.85) | 0.021 / 1.26 (1.52) | 0.000 / 1.30 (1.56) |
| γ 0.95               | 0.459 / 0.03 (0.08)       | 0.930 / 0.33 (0.57) | 0.969 / 0.56 (0.94) | 0.970 / 0.64 (0.98) | 0.970 / 0.65 (0.98) |
| wm_lr x3, γ 0.99     | 0.000 / 0.14 (0.17)       | 0.525 / 0.16 (0.19) | 0.051 / 0.38 (0.46) | 0.833 / 0.97 (1.13) | 0.013 / 1.31 (1.54) |

No episode can return more than 0.97 (LavaProof's 12-step old path), so a value above it is the critic's error.
In the control the values passed 1 while the agent still reached the goal, and it then settled on walking into
a wall for the whole 360 steps. The sweep's own seed-1 checkpoint at 180k (not kept: 40 MB; `checkpoint_probe.py`)
read the same: the critic valued that never-ending episode at 1.43; the reward head predicted +0.007 on average
(median +0.008) on replayed steps whose reward is 0; at γ 0.99 that bias alone is worth 0.007 / (1 - γ) = 0.7
to an episode that never ends. The per-window bias probe here is noisier (±0.004 between windows). wm_lr x3
does not stop it; γ 0.95 does on this seed to 200k (the small preset now uses it: config.V2_SMALL_ATARI). Also
here: the sweep's first full run at γ 0.99, LavaProof seed 0 (`dreamerv2-LavaProof-g99-full-run-s0.*`, 31cff3a):
it collapsed at ~210k, recovered by 260k, held 0.970 to 500k and collapsed for good at ~520k.
"""
import sys
import time
from dataclasses import replace

import numpy as np
import pandas as pd
import torch

from otta_lib.agents.dreamer.agent import DreamerAgent
from otta_lib.experiments.presets import worldcloner_sweep
from otta_lib.experiments.runner import train

EVERY = int(__import__("os").environ.get("EVERY", 50))
steps, seed, stem = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
overrides = {k: float(v) for k, v in (a.split("=") for a in sys.argv[4:])}
spec = next(s for s in worldcloner_sweep("small")
            if s.novelty == "LavaProof" and s.agent == "dreamerv2" and s.seed == seed)
spec = replace(spec, pre_steps=steps, post_steps=1, eval_every=10**9,
               agent_kwargs={**spec.agent_kwargs, **overrides})
rows = []
probe_rng, probe_gen = np.random.default_rng(12345), torch.Generator().manual_seed(12345)
update = DreamerAgent._update


@torch.no_grad()
def probe(agent: DreamerAgent) -> dict:
    _, batch = agent.replay.sample(agent.config.batch_size, probe_rng)
    embed = agent.wm.encoder(agent._obs_tensor(batch["obs"]))
    h, z, _, _ = agent.wm.rssm.observe(embed, torch.from_numpy(batch["action"]),
                                       torch.from_numpy(batch["is_first"]), probe_gen)
    latent, _ = agent.wm.latent(h, z)
    reward = agent.wm.reward.mean(latent).numpy()
    value = agent.slow_critic.mean(latent).numpy()
    logp, _ = agent.actor._params(latent)
    zero = batch["reward"] == 0
    filled = agent.replay.filled
    stored = np.concatenate([agent.replay.reward[s * agent.replay.stream_capacity:][:filled[s]]
                             for s in range(len(filled))])
    return {"env_step": agent.env_steps, "updates": agent.wm_updates, "reward_bias": float(reward[zero].mean()),
            "bias_horizon": float(reward[zero].mean() / (1 - agent.config.gamma)),
            "value_mean": float(value.mean()), "value_max": float(value.max()),
            "entropy": float(-(logp.exp() * logp).sum(-1).mean()), "rewarded_rows": float((stored > 0).mean())}


def probed_update(agent: DreamerAgent) -> None:
    update(agent)
    if agent.wm_updates % EVERY == 0:
        rows.append(probe(agent))


DreamerAgent._update = probed_update
torch.set_num_threads(1)
start = time.perf_counter()
table = train(spec, progress=False)
table.to_parquet(f"{stem}.episodes.parquet")
diag = pd.DataFrame(rows)
diag.to_parquet(f"{stem}.diagnostics.parquet")
print(overrides, f"wall {time.perf_counter() - start:.0f}s")
training = table[~table["eval"].astype(bool)].assign(bin=lambda t: t["env_step"] // 20_000 * 20)
by_bin = training.groupby("bin").agg(ret=("ret", "mean"), success=("ret", lambda r: (r > 0).mean()),
                                     length=("length", "mean"))
by_bin = by_bin.join(diag.assign(bin=diag["env_step"] // 20_000 * 20).groupby("bin").mean()
                     .drop(columns=["env_step"]))
print(by_bin.round(4).to_string())
