"""NovGrid overhead: steps/s of every registered env before and after injection, against the bare MiniGrid env.

For each id the three variants -- the bare base env (no wrapper), the wrapped env in its source phase and in
its target phase -- replay the same seeded random action sequence (episodes reset as they end, so reset cost counts), taking turns every
100 steps and timed in process CPU time, so that machine noise hits all three alike; the median over repeats of
each repeat's ratio is what is reported (target: >= 0.95 of the bare env).
"""

from __future__ import annotations

import platform
import time
import tracemalloc

import numpy as np

from otta_lib.bench import write_result
from otta_lib.novgrid import make_base_env, make_novgrid_env, novgrid_specs

TARGET_RATIO = 0.95
_NEVER = 10**12


def cpu_seconds(env, actions: np.ndarray) -> float:
    """Process CPU time to play ``actions``, resetting episodes as they end (so reset cost counts)."""
    start = time.process_time()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return time.process_time() - start


def bench_spec(spec, steps: int, repeats: int, seed: int = 0, chunk: int = 100) -> dict:
    """Median steps/s of the bare, source-phase and target-phase env, and the median of per-repeat ratios.

    Within a repeat the three variants take turns every ``chunk`` steps (the order rotating), so a slow spell
    of the shared machine falls on all three alike; each repeat's ratios compare times from the same window.
    """
    actions = np.random.default_rng(seed).integers(0, 7, size=steps)
    variants = {
        "bare": make_base_env(spec.env, spec.size),
        "pre": make_novgrid_env(spec.novelty, spec.env, spec.size, injection_episode=_NEVER),
        "post": make_novgrid_env(spec.novelty, spec.env, spec.size, injection_episode=0),
    }
    names = list(variants)
    rates = {name: [] for name in names}
    for repeat in range(repeats):
        for env in variants.values():
            env.reset(seed=seed + repeat)
        elapsed = dict.fromkeys(names, 0.0)
        for c, start in enumerate(range(0, steps, chunk)):
            for name in names[c % 3:] + names[:c % 3]:
                elapsed[name] += cpu_seconds(variants[name], actions[start:start + chunk])
        for name in names:
            rates[name].append(steps / elapsed[name])
    bare = np.array(rates["bare"])
    return {"id": spec.id, "novelty": spec.novelty, "env": spec.env, "size": spec.size,
            "bare_steps_per_s": float(np.median(bare)), "pre_steps_per_s": float(np.median(rates["pre"])),
            "post_steps_per_s": float(np.median(rates["post"])),
            "pre_ratio": float(np.median(np.array(rates["pre"]) / bare)),
            "post_ratio": float(np.median(np.array(rates["post"]) / bare))}


def _peak_memory_mib(spec, steps: int) -> float:
    tracemalloc.start()
    env = make_novgrid_env(spec.novelty, spec.env, spec.size, injection_episode=0)
    env.reset(seed=0)
    cpu_seconds(env, np.zeros(steps, dtype=int) + 2)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2**20


def main(steps: int = 3000, repeats: int = 7, out: str = "data/bench/novgrid.json", progress: bool = True) -> int:
    from tqdm.auto import tqdm

    specs = novgrid_specs()
    rows = [bench_spec(s, steps, repeats) for s in tqdm(specs, desc="novgrid bench", disable=not progress)]
    result = {
        "benchmark": "novgrid env steps/s, wrapped (pre/post injection) vs the bare MiniGrid base env",
        "target_ratio": TARGET_RATIO, "steps_per_repeat": steps, "repeats": repeats, "statistic": "median",
        "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine()},
        "peak_python_memory_mib_one_env": _peak_memory_mib(specs[0], 500),
        "rows": rows,
    }
    write_result(out, result)
    below = [r for r in rows if min(r["pre_ratio"], r["post_ratio"]) < TARGET_RATIO]
    print(f"{'id':48s} {'bare/s':>9s} {'pre':>6s} {'post':>6s}")
    for r in rows:
        print(f"{r['id']:48s} {r['bare_steps_per_s']:9.0f} {r['pre_ratio']:6.2f} {r['post_ratio']:6.2f}")
    print(f"{len(rows) - len(below)}/{len(rows)} ids at >= {TARGET_RATIO}x the bare env before and after injection; "
          f"written to {out}")
    return 0
