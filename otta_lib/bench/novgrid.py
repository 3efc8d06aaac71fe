"""NovGrid overhead: steps/s of every registered env before and after injection, against the bare MiniGrid env.

For each id the three variants -- the bare base env (no wrapper), the wrapped env in its source phase and in
its target phase -- replay the same seeded random action sequence (episodes reset as they end, so reset cost counts), in interleaved repeats
timed in process CPU time so that machine noise hits all three alike; the ratio of medians is what is reported
(target: >= 0.95 of the bare env).
"""

from __future__ import annotations

import json
import platform
import time
import tracemalloc
from pathlib import Path

import numpy as np

from otta_lib.novgrid import make_base_env, make_novgrid_env, novgrid_specs

TARGET_RATIO = 0.95
_NEVER = 10**12


def _steps_per_second(env, actions: np.ndarray, seed: int) -> float:
    """Steps per second of this process's CPU time (less disturbed by other work on a shared machine)."""
    env.reset(seed=seed)
    start = time.process_time()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.process_time() - start)


def bench_spec(spec, steps: int, repeats: int, seed: int = 0) -> dict:
    actions = np.random.default_rng(seed).integers(0, 7, size=steps)
    variants = {
        "bare": make_base_env(spec.env, spec.size),
        "pre": make_novgrid_env(spec.novelty, spec.env, spec.size, injection_episode=_NEVER),
        "post": make_novgrid_env(spec.novelty, spec.env, spec.size, injection_episode=0),
    }
    rates = {name: [] for name in variants}
    for _ in range(repeats):
        for name, env in variants.items():
            rates[name].append(_steps_per_second(env, actions, seed))
    median = {name: float(np.median(r)) for name, r in rates.items()}
    return {"id": spec.id, "novelty": spec.novelty, "env": spec.env, "size": spec.size,
            "bare_steps_per_s": median["bare"], "pre_steps_per_s": median["pre"],
            "post_steps_per_s": median["post"], "pre_ratio": median["pre"] / median["bare"],
            "post_ratio": median["post"] / median["bare"]}


def _peak_memory_mib(spec, steps: int) -> float:
    tracemalloc.start()
    env = make_novgrid_env(spec.novelty, spec.env, spec.size, injection_episode=0)
    _steps_per_second(env, np.zeros(steps, dtype=int) + 2, 0)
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
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(out).with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(out)
    below = [r for r in rows if min(r["pre_ratio"], r["post_ratio"]) < TARGET_RATIO]
    print(f"{'id':48s} {'bare/s':>9s} {'pre':>6s} {'post':>6s}")
    for r in rows:
        print(f"{r['id']:48s} {r['bare_steps_per_s']:9.0f} {r['pre_ratio']:6.2f} {r['post_ratio']:6.2f}")
    print(f"{len(rows) - len(below)}/{len(rows)} ids at >= {TARGET_RATIO}x the bare env before and after injection; "
          f"written to {out}")
    return 0
