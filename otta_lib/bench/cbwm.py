"""Chapter 7's bottleneck cost (issue 37 §6): CPU seconds of an update of BWM, BWM+O and CBWM against plain
DreamerV3 at equal size, and the offline pre-training throughput. Target: a CBWM update ≤ 1.15× DreamerV3's.

Each variant's agent is built as the protocol builds it for its ``source`` phase
(:func:`~otta_lib.experiments.cbwm.phase_spec` + :func:`~otta_lib.experiments.cbwm.build_agent`: pixel
observations, the scale's preset and ``cbwm_embed``, the first task pair's source scene, T1) at one torch thread.
Its replay is filled by ``fill`` env steps of acting (``learn`` below the preset's prefill: random actions, no
updates), then, after one warm-up update each, ``repeats`` rounds time, in alternation over the variants,
``updates`` full updates (``agent._update()``: replay draw, world model, actor and critic, as a run makes it)
and ``updates`` world-model steps (``agent.world_model_step(batch)``, the replay draw outside the timing), in
process CPU seconds (``time.process_time``; on a shared machine the better estimate of one dedicated core).
Ratios to ``dreamerv3`` are of the medians over rounds, measured in the same process.

"Equal size" is the same encoder, RSSM, MLP widths and depths, and schedule: the bottleneck adds its layer
(context generators, probability generator, residual) and widens the input of every head that reads the latent
(decoder, reward, continue, actor, critic) from the RSSM's feat to (k + 1)·m. The JSON has the parameters per
module and variant.

Pre-training throughput: the protocol's own :func:`~otta_lib.experiments.cbwm.pretrain` (random shifts, the
scale's pre-training updates -- world model and actor-critic, or the world model alone without
``PretrainConfig.actor_critic`` -- its validations included) for one epoch on a reduced dataset from
:func:`~otta_lib.experiments.cbwm.collect_dataset` (its size in the JSON), ``repeats`` times alternating
``dreamerv3`` and ``cbwm`` on the agents above; samples are replayed frames (world-model updates × batch ×
sequence length), per CPU-second and per wall-second.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time

import numpy as np
import torch

from otta_lib.bench import write_result
from otta_lib.bench.dreamer import _NullRecorder

TARGET = 1.15
MODULES = ("encoder", "rssm", "bottleneck", "decoder", "reward", "cont")


def _parameters(agent) -> dict:
    count = lambda m: int(sum(p.numel() for p in m.parameters()))      # noqa: E731
    out = {name: count(getattr(agent.wm, name)) for name in MODULES}
    out.update(actor=count(agent.actor), critic=count(agent.critic))
    out["total"] = sum(out.values())
    return out


def _build(config, variant: str, seed: int, fill: int):
    from otta_lib.experiments.cbwm import build_agent, phase_spec

    spec = phase_spec(config, variant, seed, config.pairs[0], "source")
    agent, eval_env = build_agent(spec, 0)
    eval_env.close()
    steps = min(fill, agent.config.prefill - agent.num_envs)      # below the prefill: acting only
    agent.learn(steps, _NullRecorder())
    if agent.wm_updates or not agent.replay.can_sample():
        raise RuntimeError(f"{variant}: {agent.env_steps} acting steps made {agent.wm_updates} updates or cannot "
                           f"fill a batch (prefill {agent.config.prefill})")
    agent._update()                                               # warm-up (allocator, first calls)
    return agent


def _wm_only(agent) -> float:
    _, batch = agent.replay.sample(agent.config.batch_size, agent.rng)
    c0 = time.process_time()
    agent.world_model_step(batch)
    return time.process_time() - c0


def _full(agent) -> float:
    c0 = time.process_time()
    agent._update()
    return time.process_time() - c0


def main(out: str = "data/bench/cbwm.json", scale: str = "small", updates: int = 8, repeats: int = 3,
         fill: int = 1024, dataset=None, seed: int = 0, pretrain_variants=("dreamerv3", "cbwm")) -> int:
    """See the module docstring. ``dataset``: the reduced pre-training :class:`DatasetConfig` (default 10 tasks
    × (6 expert + 6 random) episodes of the scale's episode limit)."""
    from otta_lib.experiments.cbwm import VARIANTS, DatasetConfig, collect_dataset, pretrain, protocol, split

    torch.set_num_threads(1)
    config = protocol(scale)
    agents = {v: _build(config, v, seed, fill) for v in VARIANTS}
    c = agents["dreamerv3"].config
    timed = {kind: {v: [] for v in VARIANTS} for kind in ("full", "world_model")}
    for _ in range(repeats):
        for kind, step in (("full", _full), ("world_model", _wm_only)):
            for v, agent in agents.items():
                timed[kind][v].append(sum(step(agent) for _ in range(updates)) / updates)
    rows = {}
    for v, agent in agents.items():
        row = {"parameters": _parameters(agent), "latent_dim": int(agent.wm.bottleneck.out_dim)}
        for kind in timed:
            row[f"{kind}_cpu_s_per_update"] = float(np.median(timed[kind][v]))
            row[f"{kind}_cpu_s_per_update_all"] = timed[kind][v]
        rows[v] = row
    for v, row in rows.items():
        for kind in timed:
            row[f"{kind}_ratio_to_dreamerv3"] = (row[f"{kind}_cpu_s_per_update"]
                                                 / rows["dreamerv3"][f"{kind}_cpu_s_per_update"])

    d = dataset or DatasetConfig(tasks=10, expert_episodes=6, random_episodes=6,
                                 max_steps=config.dataset.max_steps)
    data = collect_dataset(d, config.pairs, seed)
    pre = dataclasses.replace(config.pretrain, epochs=1)
    spent = {v: {"samples": 0, "cpu_s": 0.0, "wall_s": 0.0} for v in pretrain_variants}
    for _ in range(repeats):
        for v in pretrain_variants:
            agent, before = agents[v], agents[v].wm_updates
            t0, c0 = time.perf_counter(), time.process_time()
            pretrain(agent, data, pre, seed)
            spent[v]["cpu_s"] += time.process_time() - c0
            spent[v]["wall_s"] += time.perf_counter() - t0
            spent[v]["samples"] += (agent.wm_updates - before) * c.batch_size * c.seq_len
    for v, s in spent.items():
        rows[v]["pretrain"] = {**s, "samples_per_cpu_s": s["samples"] / s["cpu_s"],
                               "samples_per_wall_s": s["samples"] / s["wall_s"]}
    for agent in agents.values():
        agent.close()

    for v, row in rows.items():
        pre_text = (f"; pre-training {row['pretrain']['samples_per_cpu_s']:.0f} samples/CPU-s "
                    f"({row['pretrain']['samples_per_wall_s']:.0f}/wall-s)" if "pretrain" in row else "")
        print(f"{v:>9}: {row['parameters']['total'] / 1e6:.3f}M params, full update "
              f"{row['full_cpu_s_per_update']:.3f} CPU-s ({row['full_ratio_to_dreamerv3']:.2f}x dreamerv3), "
              f"world model {row['world_model_cpu_s_per_update']:.3f} CPU-s "
              f"({row['world_model_ratio_to_dreamerv3']:.2f}x){pre_text}", flush=True)
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    train_steps = int(len(split(data, "train")["reward"]))
    result = {
        "benchmark": "chapter 7's bottleneck variants against DreamerV3 at equal size: CPU-s per full and per "
                     "world-model update (alternated, median over rounds), and pre-training samples/s",
        "targets": {"cbwm_full_ratio_to_dreamerv3": TARGET},
        "meets_target": rows["cbwm"]["full_ratio_to_dreamerv3"] <= TARGET,
        "scale": scale, "preset": config.agent_kwargs.get("preset", scale),
        "cbwm_embed": config.agent_kwargs.get("cbwm_embed"), "task": f"{config.pairs[0]} T1 (source scene), pixels",
        "batch": [c.batch_size, c.seq_len], "horizon": c.horizon, "threads": 1,
        "n_envs": config.online.n_envs, "fill_env_steps": int(agents["dreamerv3"].env_steps),
        "updates": updates, "repeats": repeats,
        "equal_size": "same encoder, RSSM, MLP widths/depths and schedule; the bottleneck variants add the CEM "
                      "layer and their heads (decoder, reward, continue, actor, critic) read a latent of "
                      "(k + 1) * m instead of the RSSM's feat (latent_dim per row)",
        "world_model_timing": "agent.world_model_step(batch) alone; the replay draw is outside the timing",
        "pretrain_dataset": {**dataclasses.asdict(d), "steps": int(len(data["reward"])), "train_steps": train_steps,
                             "epochs_per_repeat": 1, "pad": pre.pad,
                             "validations_per_epoch": pre.validations_per_epoch, "actor_critic": pre.actor_critic,
                             "note": "the protocol's pretrain() timed whole, its validations included"},
        "machine": {"python": platform.python_version(), "torch": torch.__version__,
                    "processor": platform.processor() or platform.machine()},
        "cpus": os.cpu_count(), "load_average_at_end": load, "rows": rows}
    write_result(out, result)
    return 0
