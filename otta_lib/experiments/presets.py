"""Each experiment's sweep at each scale: ``smoke`` (CI plumbing), ``small`` (this 2-core machine), ``paper``.

``paper`` is the thesis's configuration (appendix: PPO Configuration; Environment Details: DoorKeyChange 8×8,
5M steps before and 3M after the novelty; 10 seeds × 5 parallel envs on MiniGrid). ``small`` keeps the task and
the agent but shrinks the grid to 6×6 (the smallest two-key DoorKey where neither key can wall off the other)
and the budget to 500k steps before and 300k after the novelty.
"""

from __future__ import annotations

from dataclasses import replace

from otta_lib.experiments.spec import SCALES, RunSpec

_NOVGRID = {
    "smoke": dict(size=6, pre_steps=1024, post_steps=1024, n_envs=2, eval_every=1024, eval_episodes=1,
                  max_episode_steps=50, agent_kwargs={"n_steps": 256, "batch_size": 128, "n_epochs": 2},
                  seeds=(0, 1)),
    "small": dict(size=6, pre_steps=500_000, post_steps=300_000, n_envs=4, eval_every=40_000, eval_episodes=5,
                  agent_kwargs={"n_steps": 512}, seeds=(0, 1, 2, 3, 4)),
    "paper": dict(size=8, pre_steps=5_000_000, post_steps=3_000_000, n_envs=5, eval_every=100_000,
                  eval_episodes=10, agent_kwargs={}, seeds=tuple(range(10))),
}


def novgrid_sweep(scale: str) -> list[RunSpec]:
    """Chapter 3's study: PPO through DoorKeyChange on the two-key DoorKey."""
    preset = dict(_NOVGRID[scale])
    seeds = preset.pop("seeds")
    return [RunSpec(experiment="novgrid", novelty="DoorKeyChange", agent="ppo", seed=s, scale=scale, **preset)
            for s in seeds]


# Chapter 6: WorldCloner and PPO on DoorKeyChange (DoorKey), LavaProof and LavaHurts (LavaShortcutMaze). Both
# agents act in the same number of real envs (3), WorldCloner adding 2 imagined columns after detection (η = 0.6).
_WORLDCLONER = {
    "smoke": dict(sizes={"DoorKeyChange": 6, "LavaProof": 6, "LavaHurts": 6},
                  budgets=dict.fromkeys(("DoorKeyChange", "LavaProof", "LavaHurts"), (768, 768)),
                  n_envs=3, eval_every=768, eval_episodes=1, max_episode_steps=40,
                  agent_kwargs={"n_steps": 128, "batch_size": 64, "n_epochs": 1}, seeds=(0,)),
    # DoorKey-6x6 needs about 500k steps for PPO to converge (the NovGrid study); the lava maze is a fixed layout.
    "small": dict(sizes={"DoorKeyChange": 6, "LavaProof": 6, "LavaHurts": 6},
                  budgets={"DoorKeyChange": (500_000, 300_000), "LavaProof": (300_000, 300_000),
                           "LavaHurts": (300_000, 300_000)},
                  n_envs=3, eval_every=20_000, eval_episodes=5, max_episode_steps=None,
                  agent_kwargs={"n_steps": 512}, seeds=(0, 1, 2, 3, 4)),
    # The thesis injects after 50k episodes on 8x8 grids with 3 runs; the runner injects by env steps.
    "paper": dict(sizes={"DoorKeyChange": 8, "LavaProof": 8, "LavaHurts": 8},
                  budgets=dict.fromkeys(("DoorKeyChange", "LavaProof", "LavaHurts"), (2_500_000, 2_500_000)),
                  n_envs=3, eval_every=50_000, eval_episodes=10, max_episode_steps=None,
                  agent_kwargs={}, seeds=(0, 1, 2)),
}


def worldcloner_sweep(scale: str) -> list[RunSpec]:
    """Chapter 6's study: WorldCloner and PPO through DoorKeyChange, LavaProof and LavaHurts."""
    preset = dict(_WORLDCLONER[scale])
    sizes, seeds = preset.pop("sizes"), preset.pop("seeds")
    budgets = preset.pop("budgets")  # novelty -> (steps before, steps after the injection)
    return [RunSpec(experiment="worldcloner", novelty=novelty, size=size, agent=agent, seed=seed, scale=scale,
                    pre_steps=budgets[novelty][0], post_steps=budgets[novelty][1], **preset)
            for novelty, size in sizes.items() for agent in ("worldcloner", "ppo") for seed in seeds]


EXPERIMENTS = {"novgrid": novgrid_sweep, "worldcloner": worldcloner_sweep}


def sweep(experiment: str, scale: str, seeds=None, agents=None, envs=None) -> list[RunSpec]:
    """The preset sweep of ``experiment`` at ``scale``, optionally narrowed (or re-seeded) by the filters.

    ``seeds`` replaces the preset's seeds; ``agents`` and ``envs`` (novelty names) keep only matching specs.
    """
    if experiment not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {experiment!r}; allowed: {sorted(EXPERIMENTS)}")
    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; allowed: {list(SCALES)}")
    specs = EXPERIMENTS[experiment](scale)
    if seeds is not None:
        template = {(s.novelty, s.env, s.agent): s for s in specs}
        specs = [replace(t, seed=seed) for t in template.values() for seed in seeds]
    for name, allowed in (("agent", agents), ("novelty", envs)):
        if allowed is None:
            continue
        known = {getattr(s, name) for s in specs}
        unknown = set(allowed) - known
        if unknown:
            raise ValueError(f"unknown {name}s {sorted(unknown)} for {experiment}; allowed: {sorted(known)}")
        specs = [s for s in specs if getattr(s, name) in allowed]
    return specs
