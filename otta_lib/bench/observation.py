"""The fast NovGrid observation against MiniGrid's: env steps/s and ``gen_obs`` time per call, in one process.

For each env, two copies -- built with and without :mod:`otta_lib.novgrid.observation` -- replay the same seeded
random action sequence (episodes reset as they end), taking turns every ``chunk`` steps and timed in process CPU
time, so that machine noise hits both alike; the median over repeats is reported. ``gen_obs`` is timed on the
states of one more rollout: at every step each of the two functions renders the same state once (order
alternating). Each env is run with Python-int actions and with ``np.int64`` ones (what an SB3 vector env steps with).

``otta bench observation`` (writes ``data/bench/observation.json``; ``--steps``/``--repeats`` as the CLI's)
"""

from __future__ import annotations

import json
import platform
import sys
import time

import numpy as np
from minigrid.minigrid_env import MiniGridEnv

from otta_lib.bench import write_result
from otta_lib.bench.novgrid import cpu_seconds
from otta_lib.novgrid import make_novgrid_env, observation

ENVS = (("DoorKeyChange", "TwoKeyDoorKey", 6), ("LavaProof", "LavaShortcutMaze", 6))


def _make(novelty, env, size, fast: bool, injection_step: int):
    made = make_novgrid_env(novelty, env, size, injection_step=injection_step)
    if not fast:
        observation.uninstall(made.unwrapped)
    assert observation.is_installed(made.unwrapped) == fast
    return made


def bench_env(novelty, env, size, steps: int = 20_000, repeats: int = 3, chunk: int = 1000, seed: int = 0,
              numpy_actions: bool = False) -> dict:
    """``numpy_actions``: step with ``np.int64`` actions (as an SB3 vector env does) instead of Python ints
    (MiniGrid's ``action == self.actions.forward`` costs more with a numpy integer, the same in both variants)."""
    actions = np.random.default_rng(seed).integers(0, 7, size=steps)
    actions = list(actions) if numpy_actions else actions.tolist()
    rates = {"minigrid": [], "fast": []}
    for repeat in range(repeats):
        variants = {"minigrid": _make(novelty, env, size, False, steps // 2),
                    "fast": _make(novelty, env, size, True, steps // 2)}
        for made in variants.values():
            made.reset(seed=seed + repeat)
        elapsed = dict.fromkeys(variants, 0.0)
        for c, start in enumerate(range(0, steps, chunk)):
            for name in (("minigrid", "fast") if c % 2 == 0 else ("fast", "minigrid")):
                elapsed[name] += cpu_seconds(variants[name], actions[start:start + chunk])
        for name in variants:
            rates[name].append(steps / elapsed[name])

    # gen_obs per call, on the states of one rollout
    made = _make(novelty, env, size, True, steps // 2)
    base = made.unwrapped
    made.reset(seed=seed)
    clock = time.perf_counter
    spent = {"minigrid": 0.0, "fast": 0.0}
    for t, action in enumerate(actions):
        _, _, terminated, truncated, _ = made.step(action)
        for name in (("minigrid", "fast") if t % 2 == 0 else ("fast", "minigrid")):
            fn = MiniGridEnv.gen_obs if name == "minigrid" else observation.fast_gen_obs
            start = clock()
            fn(base)
            spent[name] += clock() - start
        if terminated or truncated:
            made.reset()
    minigrid_rate, fast_rate = float(np.median(rates["minigrid"])), float(np.median(rates["fast"]))
    per_call = {name: spent[name] / steps * 1e6 for name in spent}
    return {"novelty": novelty, "env": env, "size": size, "steps": steps, "repeats": repeats,
            "actions": "numpy int64" if numpy_actions else "python int",
            "minigrid_steps_per_s": minigrid_rate, "fast_steps_per_s": fast_rate,
            "steps_per_s_ratio": fast_rate / minigrid_rate,
            "per_repeat_ratios": [f / m for f, m in zip(rates["fast"], rates["minigrid"])],
            "minigrid_gen_obs_us": per_call["minigrid"], "fast_gen_obs_us": per_call["fast"],
            "gen_obs_ratio": per_call["minigrid"] / per_call["fast"]}


def main(steps: int = 20_000, repeats: int = 3, out: str = "data/bench/observation.json") -> int:
    """Bench every env with Python-int and ``np.int64`` actions; write the JSON table to ``out``; returns 0."""
    for name, value in (("steps", steps), ("repeats", repeats)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    rows = [bench_env(*spec, steps=steps, repeats=repeats, numpy_actions=numpy_actions)
            for spec in ENVS for numpy_actions in (False, True)]
    result = {"benchmark": "NovGrid env steps/s and gen_obs time per call: otta_lib.novgrid.observation against "
                           "MiniGrid's own gen_obs, same process, same seeded random actions",
              "statistic": "median over repeats (process CPU time)",
              "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine()},
              "rows": rows}
    write_result(out, result)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:3]))
