"""Dreamer throughput on CPU: world-model updates/s, full updates/s, the replay-sampling share, acting speed.

Two model sizes, each on two tasks:

* the ``small`` preset (one torch thread, as a sweep runs it) and an *XS-equivalent* DreamerV3 (Table B.1 XS:
  GRU 256, 32×32 latents, 1×256 MLPs, CNN multiplier 24; batch 16×64, horizon 15; two torch threads) -- the
  size of sheeprl 0.8.4's ``dreamer_v3_XS`` (3.16M parameters);
* a discrete toy env with a 16-d float vector observation (``vector_dummy``; a 64×64×3 uint8 frame variant,
  ``pixels_dummy``, is there too) -- or, for the ``small``
  preset, NovGrid DoorKey-6 with the flattened 7×7×3 view, the chapter-6 observation -- and dm_control cartpole
  swing-up with its state observation (continuous actions).

The replay is filled by ``prefill`` random steps through ``DreamerAgent.learn`` (no updates), then ``updates``
world-model-only steps and ``updates`` full steps (world model + actor + critic) are timed with wall-clock time
after one warm-up step each (wall clock, and process CPU time, which on a shared machine is the better
estimate of what one dedicated core would take at one thread); the sampling share is replay-sampling time over full-update time. Acting speed is
env steps/s of ``learn`` during prefill (RSSM filter + random action + env step, the policy's cost is the same
network passes). Peak RSS is the process's maximum resident set (``resource.getrusage``), so it is the largest
of all the configurations measured before it.

For the preset sizes (one thread) it also measures how close an update comes to the machine's own limit: the
matmul FLOPs of one full update (``torch.utils.flop_counter``, forward and backward) over the CPU time of an
update, as a fraction of the rate one core reaches doing only those matmuls, at the same shapes and counts, in
the same process just after (:func:`flop_fraction`). A fraction near 1 leaves nothing to gain but fewer FLOPs;
a small one says the time goes to everything else (Python, small ops, sampling, the optimiser).

On a machine shared with other jobs, two torch threads are far slower than one (OpenMP threads wait on each
other when either is descheduled), and the same update has taken 1.2 and 2.9 CPU-s on this machine an hour
apart. So these numbers are never compared with another implementation's published rate: sheeprl runs side by
side with ours, in the same session, in ``make bench-peers`` (:mod:`otta_lib.bench.dreamer_peers`).
"""

from __future__ import annotations

import collections
import json
import os
import platform
import resource
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch


class RandomDummy(gym.Env):
    """Discrete(4) actions and random observations from a seeded generator -- 64×64×3 uint8 frames
    (``pixels``) or a 16-d float vector (``vector``) -- in episodes of 128 steps; reward 1 when the action
    equals the step count mod 4, else 0."""

    def __init__(self, kind: str):
        self.kind = kind
        self.observation_space = (gym.spaces.Box(0, 255, (64, 64, 3), np.uint8) if kind == "pixels"
                                  else gym.spaces.Box(-np.inf, np.inf, (16,), np.float32))
        self.action_space = gym.spaces.Discrete(4)
        self._rng = np.random.default_rng(0)

    def _obs(self):
        if self.kind == "pixels":
            return self._rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
        return self._rng.standard_normal(16).astype(np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), float(action == self.t % 4), False, self.t >= 128, {}


class _NullRecorder:
    def step(self, **_):
        pass


def _venv(task: str, n_envs: int):
    from stable_baselines3.common.vec_env import DummyVecEnv

    if task in ("pixels_dummy", "vector_dummy"):
        return DummyVecEnv([lambda: RandomDummy(task.split("_")[0])] * n_envs)
    if task == "novgrid_vector":
        from otta_lib.agents.ppo import flat_image_wrappers
        from otta_lib.novgrid import make_novgrid_sb3_vec_env

        return make_novgrid_sb3_vec_env("DoorKeyChange", n_envs, size=6, injection_step=10**9,
                                        wrappers=flat_image_wrappers())
    if task == "cartpole_state":
        from otta_lib.control.registry import make_control_sb3_vec_env

        return make_control_sb3_vec_env("CartpolePoleLengthIncrease", n_envs, injection_step=10**9)
    raise ValueError(f"unknown bench task {task!r}")


def _config(size: str, version: str = "v3"):
    from otta_lib.agents.dreamer import DreamerConfig

    # A prefill that is never reached keeps learn() to acting; 1e5 steps of replay is plenty for timing.
    make = DreamerConfig.v3 if version == "v3" else DreamerConfig.v2
    return make(size, prefill=10**9, capacity=100_000)


def measure(size: str, task: str, updates: int = 10, prefill: int = 2048, threads: int = 1,
            n_envs: int = 3, seed: int = 0, version: str = "v3", with_flops: bool = False) -> dict:
    """Time one (size, task) configuration; see the module docstring."""
    from otta_lib.agents.dreamer import DreamerAgent

    torch.set_num_threads(threads)
    config = _config(size, version)
    agent = DreamerAgent(_venv(task, n_envs), config, seed)
    params = sum(p.numel() for m in (agent.wm, agent.actor, agent.critic) for p in m.parameters())
    start, cpu0 = time.perf_counter(), time.process_time()
    agent.learn(prefill, _NullRecorder())          # prefill is never reached: acting only, no updates
    act_rate = agent.env_steps / (time.perf_counter() - start)
    act_cpu_rate = agent.env_steps / (time.process_time() - cpu0)

    sample_s = []
    replay_sample = agent.replay.sample

    def sample(*args):
        t0 = time.perf_counter()
        out = replay_sample(*args)
        sample_s.append(time.perf_counter() - t0)
        return out

    agent.replay.sample = sample

    def wm_only():
        _, batch = agent.replay.sample(config.batch_size, agent.rng)
        agent.world_model_step(batch)

    full = agent._update          # the whole update as a run makes it, the selector's feedback included

    rates = {}
    for name, fn in (("world_model", wm_only), ("full", full)):
        fn()                                        # warm-up (allocator, first-call overheads)
        sample_s.clear()
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(updates):
            fn()
        elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
        rates[name] = {"updates_per_s": updates / elapsed, "s_per_update": elapsed / updates,
                       "cpu_s_per_update": cpu / updates, "sampling_share": float(np.sum(sample_s) / elapsed)}
    flops = flop_fraction(agent, rates["full"]["cpu_s_per_update"]) if with_flops else {}
    agent.close()
    row = {**flops, "version": version, "size": size, "task": task, "threads": threads, "n_envs": n_envs, "parameters": int(params),
           "batch": [config.batch_size, config.seq_len], "horizon": config.horizon,
           "model": config.size.__dict__, "acting_env_steps_per_s": act_rate,
           "acting_env_steps_per_cpu_s": act_cpu_rate,
           "world_model_cpu_s_per_update": rates["world_model"]["cpu_s_per_update"],
           "full_cpu_s_per_update": rates["full"]["cpu_s_per_update"],
           "world_model_updates_per_s": rates["world_model"]["updates_per_s"],
           "full_updates_per_s": rates["full"]["updates_per_s"],
           "s_per_full_update": rates["full"]["s_per_update"],
           "replay_sampling_share_of_update": rates["full"]["sampling_share"],
           "peak_rss_mib_so_far": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    return row


def _matmul_ops():
    from torch.ops import aten

    return {aten.mm.default: (0, 1), aten.addmm.default: (1, 2), aten.bmm.default: (0, 1)}


def _matmul_shapes(agent) -> collections.Counter:
    """The (a, b) shapes of every matmul one full update makes (forward and backward), with their counts."""
    from torch.utils._python_dispatch import TorchDispatchMode

    ops, shapes = _matmul_ops(), collections.Counter()

    class Shapes(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func in ops:
                i, j = ops[func]
                shapes[(func.__name__, tuple(args[i].shape), tuple(args[j].shape))] += 1
            return func(*args, **(kwargs or {}))

    with Shapes():
        agent._update()
    return shapes


def _matmul_seconds(shapes: collections.Counter, repeats: int = 5) -> tuple[float, float]:
    """(FLOPs, best CPU seconds over ``repeats``) of running every matmul in ``shapes`` as many times as counted."""
    generator = torch.Generator().manual_seed(0)
    work = [(torch.randn(a, generator=generator), torch.randn(b, generator=generator), n)
            for (_, a, b), n in shapes.items()]
    total = sum(2 * np.prod(a.shape) * b.shape[-1] * n for a, b, n in work)
    best = np.inf
    for _ in range(repeats):
        c0 = time.process_time()
        for a, b, n in work:
            for _ in range(n):
                torch.matmul(a, b)
        best = min(best, time.process_time() - c0)
    return float(total), float(best)


def flop_fraction(agent, cpu_s_per_update: float) -> dict:
    """The matmul FLOPs of one full update, the rate one core reaches on those matmuls alone, and the fraction
    of that rate the whole update achieves (see the module docstring)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        agent._update()
    flops = float(counter.get_total_flops())
    shapes = _matmul_shapes(agent)
    matmul_flops, matmul_s = _matmul_seconds(shapes)
    peak = matmul_flops / matmul_s
    return {"flops_per_update": flops, "matmul_calls_per_update": int(sum(shapes.values())),
            "matmul_peak_flops_per_cpu_s": peak, "update_flops_per_cpu_s": flops / cpu_s_per_update,
            "flop_fraction_of_peak": flops / cpu_s_per_update / peak}


def main(out: str = "data/bench/dreamer.json", size: str = "small", updates: int = 6, xs_updates: int = 3,
         tasks=None) -> int:
    """Smoke; the preset ``size`` (V3 and V2) at one thread; XS at one thread and at two (sheeprl's setting)."""
    plan = [("v3", "smoke", "novgrid_vector", 1), ("v3", size, "novgrid_vector", 1),
            ("v2", size, "novgrid_vector", 1), ("v3", size, "cartpole_state", 1),
            ("v3", "xs", "vector_dummy", 1), ("v3", "xs", "cartpole_state", 1),
            ("v3", "xs", "vector_dummy", 2), ("v3", "xs", "cartpole_state", 2)]
    if tasks is not None:
        plan = [p for p in plan if p[2] in tasks]
    rows = []
    for version, s, task, threads in plan:
        rows.append(measure(s, task, updates=xs_updates if s == "xs" else updates, threads=threads,
                            version=version, with_flops=s == size))
        r = rows[-1]
        if "flop_fraction_of_peak" in r:
            print(f"{version} {s:>6} {task:<15} {r['flops_per_update'] / 1e9:.3f} GFLOP per update; one core's "
                  f"matmul rate at its shapes {r['matmul_peak_flops_per_cpu_s'] / 1e9:.2f} GFLOP/s; the update "
                  f"reaches {r['update_flops_per_cpu_s'] / 1e9:.2f} GFLOP/s = {100 * r['flop_fraction_of_peak']:.1f}%")
        print(f"{version} {s:>6} {task:<15} {threads}thr {r['parameters'] / 1e6:6.2f}M params: "
              f"wm {r['world_model_updates_per_s']:6.2f}/s, full {r['full_updates_per_s']:6.2f}/s "
              f"({r['s_per_full_update']:.3f} s; CPU {r['full_cpu_s_per_update']:.3f} s), sampling {100 * r['replay_sampling_share_of_update']:.2f}%, "
              f"acting {r['acting_env_steps_per_s']:.0f} steps/s ({r['acting_env_steps_per_cpu_s']:.0f}/CPU-s), peak RSS {r['peak_rss_mib_so_far']:.0f} MiB",
              flush=True)
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    result = {"benchmark": "Dreamer (V3 code) CPU throughput: world-model and full updates/s, sampling share",
              "peers": "sheeprl side by side: make bench-peers -> data/bench/dreamer_peers.json",
              "machine": {"python": platform.python_version(), "torch": torch.__version__,
                          "processor": platform.processor() or platform.machine()},
              "timer": "wall clock", "load_average_at_end": load, "cpus": os.cpu_count(), "updates_timed": updates, "rows": rows,
              "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(out).with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(out)
    print(f"written to {out}; against sheeprl, measured side by side: make bench-peers")
    return 0


def selectors(out: str = "data/bench/dreamer_selectors.json", updates: int = 6, repeats: int = 3,
              prefill: int = 4096) -> int:
    """Chapter 5's replay cost at the ``small`` preset (one thread, NovGrid DoorKey-6, 3 sub-envs): CPU seconds of
    a full update for DreamerV3 (uniform), DreamerV3 + Curious Replay and DOPS, timed in alternation (``repeats``
    rounds of ``updates`` each), and the share of an update spent drawing from the replay and writing priorities
    back (``selector.sample`` + ``selector.update``). Targets (issue 36): that share ≤ 5%, DOPS ≤ 1.1× uniform."""
    from dataclasses import replace

    from otta_lib.agents import get_family
    from otta_lib.experiments.presets import sweep

    torch.set_num_threads(1)
    base = next(s for s in sweep("dops", "small") if s.agent == "dreamerv3" and s.novelty == "DoorKeyChange")
    agents = {}
    for name in ("dreamerv3", "dreamerv3-cr", "dops"):
        spec = replace(base, agent=name, agent_kwargs={"preset": "small", "prefill": 10**9})
        built = get_family(name).build(spec, spec.agent_config()).agent
        built.learn(prefill, _NullRecorder())
        selector, spent = built.replay.selector, []
        for method in ("sample", "update"):
            def timed(*args, _f=getattr(selector, method)):
                c0 = time.process_time()
                out = _f(*args)
                spent.append(time.process_time() - c0)
                return out
            setattr(selector, method, timed)
        built._update()                          # warm-up
        agents[name] = (built, spent)
    cpu = {name: [] for name in agents}
    share = {name: [] for name in agents}
    for _ in range(repeats):
        for name, (agent, spent) in agents.items():
            spent.clear()
            c0 = time.process_time()
            for _ in range(updates):
                agent._update()
            elapsed = time.process_time() - c0
            cpu[name].append(elapsed / updates)
            share[name].append(sum(spent) / elapsed)
    rows = {name: {"cpu_s_per_update": float(np.median(cpu[name])), "cpu_s_per_update_all": cpu[name],
                   "selector_share_of_update": float(np.median(share[name]))} for name in agents}
    for name in agents:
        rows[name]["ratio_to_uniform"] = rows[name]["cpu_s_per_update"] / rows["dreamerv3"]["cpu_s_per_update"]
        print(f"{name:>13}: {rows[name]['cpu_s_per_update']:.3f} CPU-s per update "
              f"({rows[name]['ratio_to_uniform']:.2f}x uniform), replay draw + priority write-back "
              f"{100 * rows[name]['selector_share_of_update']:.2f}% of it", flush=True)
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    result = {"benchmark": "chapter 5's replay selectors at the small preset: CPU-s per full update, alternated",
              "targets": {"selector_share_of_update": 0.05, "dops_ratio_to_uniform": 1.1},
              "machine": {"python": platform.python_version(), "torch": torch.__version__,
                          "processor": platform.processor() or platform.machine()},
              "load_average_at_end": load, "updates": updates, "repeats": repeats, "rows": rows}
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(out).with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(out)
    return 0
