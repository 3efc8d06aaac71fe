"""Runner overhead: env steps/s of ``otta_lib.experiments.runner.train`` against bare SB3 PPO on the bare env.

Both train PPO with the same hyper-parameters, number of envs and flattened-image observation, one torch
thread, for the same number of steps; ours goes through the novelty wrappers, the global injection clock and the
episode recorder (evaluation switched off, since the bare loop has none). Repeats alternate the two and are timed
in process CPU time; the median of per-repeat ratios is reported (target: >= 0.9).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import torch

from otta_lib.agents.ppo import flat_image_wrappers, make_ppo
from otta_lib.bench import write_result
from otta_lib.experiments.presets import sweep
from otta_lib.experiments.runner import train
from otta_lib.novgrid import make_base_env

TARGET_RATIO = 0.9


def _bare_sb3(spec) -> float:
    from stable_baselines3.common.vec_env import DummyVecEnv

    def make():
        env = make_base_env(spec.env, spec.size)
        for wrapper in flat_image_wrappers():
            env = wrapper(env)
        return env
    venv = DummyVecEnv([make for _ in range(spec.n_envs)])
    model = make_ppo(venv, spec.agent_config().ppo, spec.seed)
    start = time.process_time()
    model.learn(total_timesteps=spec.total_steps)
    return spec.total_steps / (time.process_time() - start)


def _ours(spec) -> float:
    start = time.process_time()
    train(spec, progress=False)
    return spec.total_steps / (time.process_time() - start)


def main(steps: int = 16384, repeats: int = 3, out: str = "data/bench/runner.json") -> int:
    torch.set_num_threads(1)
    spec = replace(sweep("novgrid", "small")[0], pre_steps=steps // 2, post_steps=steps // 2, eval_every=0,
                   eval_episodes=0)
    bare, ours = [], []
    for _ in range(repeats):
        bare.append(_bare_sb3(spec))
        ours.append(_ours(spec))
    ratios = np.array(ours) / np.array(bare)
    result = {"benchmark": "PPO runner env steps/s vs bare SB3 PPO on the bare MiniGrid env (same hyper-parameters)",
              "env": spec.env_id, "n_envs": spec.n_envs, "steps": steps, "repeats": repeats,
              "agent_kwargs": spec.agent_config().ppo.as_dict(), "bare_steps_per_s": [float(v) for v in bare],
              "ours_steps_per_s": [float(v) for v in ours], "median_ratio": float(np.median(ratios)),
              "target_ratio": TARGET_RATIO}
    write_result(out, result)
    print(f"runner: {np.median(ours):.0f} steps/s vs bare SB3 {np.median(bare):.0f} steps/s; "
          f"median ratio {np.median(ratios):.3f} (target >= {TARGET_RATIO}); written to {out}")
    return 0
