"""Each experiment's sweep at each scale: ``smoke`` (CI plumbing), ``small`` (this 2-core machine), ``paper``.

``paper`` is the thesis's configuration (appendix: PPO Configuration; Environment Details: DoorKeyChange 8×8,
5M steps before and 3M after the novelty; 10 seeds × 5 parallel envs on MiniGrid). ``small`` keeps the task and
the agent but shrinks the grid to 6×6 (the smallest two-key DoorKey where neither key can wall off the other)
and the budget to 900k steps before and 300k after the novelty, 10 seeds.
"""

from __future__ import annotations

from dataclasses import replace

from otta_lib.experiments.spec import SCALES, RunSpec

_NOVGRID = {
    "smoke": dict(size=6, pre_steps=1024, post_steps=1024, n_envs=2, eval_every=1024, eval_episodes=1,
                  max_episode_steps=50, agent_kwargs={"n_steps": 256, "batch_size": 128, "n_epochs": 2},
                  seeds=(0, 1)),
    # 900k before the injection: chapter 3's PPO (4 sub-envs, 512-step rollouts) on the DoorKey-6x6 source reached
    # the bar (last-100 mean >= 0.9079, 95% of its best converged return) at 256k-787k env steps in 9 of 10 seeds
    # and never in 1.2M in one (data/pilots/ppo-doorkey-budget, issue 34); at 500k 7 of 10 had. 900k is a sixth
    # above the slowest converging seed, so "re-converges after the novelty" is asked of runs that converged before.
    "small": dict(size=6, pre_steps=900_000, post_steps=300_000, n_envs=4, eval_every=40_000, eval_episodes=5,
                  agent_kwargs={"n_steps": 512}, seeds=tuple(range(10))),
    "paper": dict(size=8, pre_steps=5_000_000, post_steps=3_000_000, n_envs=5, eval_every=100_000,
                  eval_episodes=10, agent_kwargs={}, seeds=tuple(range(10))),
}


def novgrid_sweep(scale: str) -> list[RunSpec]:
    """Chapter 3's study: PPO through DoorKeyChange on the two-key DoorKey."""
    preset = dict(_NOVGRID[scale])
    seeds = preset.pop("seeds")
    return [RunSpec(experiment="novgrid", novelty="DoorKeyChange", agent="ppo", seed=s, scale=scale, **preset)
            for s in seeds]


# Chapter 6: WorldCloner, PPO and DreamerV2 on DoorKeyChange (DoorKey), LavaProof and LavaHurts
# (LavaShortcutMaze). All agents act in the same number of real envs (3) for the same env steps, WorldCloner adding
# 2 imagined columns after detection (η = 0.6). ``agent_kwargs`` are PPO's (both PPO agents), ``dreamer_kwargs``
# DreamerV2's: its size preset of the same name (``small``: train ratio 4, see otta_lib.agents.dreamer.config).
_WORLDCLONER = {
    "smoke": dict(sizes={"DoorKeyChange": 6, "LavaProof": 6, "LavaHurts": 6},
                  budgets=dict.fromkeys(("DoorKeyChange", "LavaProof", "LavaHurts"), (768, 768)),
                  n_envs=3, eval_every=768, eval_episodes=1, max_episode_steps=40,
                  agent_kwargs={"n_steps": 128, "batch_size": 64, "n_epochs": 1}, seeds=(0,),
                  dreamer_kwargs={"preset": "smoke", "train_ratio": 8.0}),
    # DoorKey-6x6 needs about 500k steps for PPO to converge (the NovGrid study); the lava maze is a fixed layout.
    # LavaHurts: PPO learns the lava path in under 30k steps (3-seed pilot: last-100 return 0.992-0.993 at 30k);
    # after 300k on it, none of the five first small runs recovered in 300k post-novelty steps (return 0), and
    # in a 30k + 500k pilot 2 of 3 seeds found the long path (after ~100k and ~250k), one did not.
    "small": dict(sizes={"DoorKeyChange": 6, "LavaProof": 6, "LavaHurts": 6},
                  budgets={"DoorKeyChange": (500_000, 300_000), "LavaProof": (300_000, 300_000),
                           "LavaHurts": (30_000, 500_000)},
                  n_envs=3, eval_every=20_000, eval_episodes=5, max_episode_steps=None,
                  agent_kwargs={"n_steps": 512}, seeds=(0, 1, 2, 3, 4), dreamer_kwargs={"preset": "small"}),
    # The thesis injects after 50k episodes on 8x8 grids with 3 runs; the runner injects by env steps.
    "paper": dict(sizes={"DoorKeyChange": 8, "LavaProof": 8, "LavaHurts": 8},
                  budgets=dict.fromkeys(("DoorKeyChange", "LavaProof", "LavaHurts"), (2_500_000, 2_500_000)),
                  n_envs=3, eval_every=50_000, eval_episodes=10, max_episode_steps=None,
                  agent_kwargs={}, seeds=(0, 1, 2), dreamer_kwargs={"preset": "paper", "domain": "atari"}),
}
WORLDCLONER_AGENTS = ("worldcloner", "ppo", "dreamerv2")
# The imagination ablation (WorldCloner adapting on real data only) where WorldCloner did not recover at small:
# on LavaHurts all five WorldCloner runs stayed at return 0 for 500k post-novelty steps while PPO recovered in 4.
IMAGINATION_ABLATION = ("worldcloner-real", "LavaHurts")


def worldcloner_sweep(scale: str) -> list[RunSpec]:
    """Chapter 6's study: WorldCloner, PPO and DreamerV2 through DoorKeyChange, LavaProof and LavaHurts.

    At ``small`` it adds the imagination ablation :data:`IMAGINATION_ABLATION` on LavaHurts."""
    preset = dict(_WORLDCLONER[scale])
    sizes, seeds = preset.pop("sizes"), preset.pop("seeds")
    budgets = preset.pop("budgets")  # novelty -> (steps before, steps after the injection)
    ppo_kwargs, own_kwargs = preset.pop("agent_kwargs"), {"dreamerv2": preset.pop("dreamer_kwargs")}

    def agents(novelty):
        ablation = scale == "small" and novelty == IMAGINATION_ABLATION[1]
        return WORLDCLONER_AGENTS + ((IMAGINATION_ABLATION[0],) if ablation else ())

    return [RunSpec(experiment="worldcloner", novelty=novelty, size=size, agent=agent, seed=seed, scale=scale,
                    pre_steps=budgets[novelty][0], post_steps=budgets[novelty][1],
                    agent_kwargs=own_kwargs.get(agent, ppo_kwargs), **preset)
            for novelty, size in sizes.items() for agent in agents(novelty) for seed in seeds]


# Chapter 4: the eleven agents (PPO and ten exploration methods) through five novelties. ``paper`` is the appendix
# ("Environment Details": steps before/after the novelty and grid sizes; 10 seeds x 5 envs on MiniGrid, 5 seeds
# x 10 envs on the walker). MiniGrid's LavaCrossing ("LavaMaze") needs an odd size, so the thesis's 8x8 lava
# mazes are 9x9 here. ``small`` fits this 2-core machine: the smallest grid of each env and budgets chosen from a
# PPO pilot (see notebooks/02_exploration.ipynb). The pilot's PPO did not learn LavaCrossing-7x7 in 200k steps
# (the thesis gives it 5M), so small runs both lava novelties on Chapter 6's fixed LavaShortcutMaze-6x6, where
# PPO converges in about 50k; the walker does not learn at a small budget either. The continuous task at small is
# cartpole *balance* with the pole lengthened 1 -> 4 m (1 -> 2 m does not hurt a balancing policy),
# CartpoleBalancePoleLengthIncrease at 300k + 250k: in a 3-seed pilot PPO reached a source asymptote of 997-998
# by 140k-184k steps, dropped to 436-620 at the injection and recovered to 963-998 within 250k. It replaced
# cartpole swing-up at 100k + 100k, on which no agent learned anything (returns 140-220), with the chapter's rerun.
# Neither is the thesis's walker task, and the notebook never places them under the walker's numbers. At smoke,
# cartpole runs 2,000 + 2,000 steps: in 2 envs, two 1,000-step episodes per phase, the injection on an episode
# boundary (at 2,048 the second pair straddles it and counts as source episodes, leaving the target phase none,
# on which notebook 02 stops): 8,096 steps of training and evaluation a run instead of 14,192 at 4,096 + 4,096.
_EXPLORATION = {
    "smoke": dict(tasks={"DoorKeyChange": ("TwoKeyDoorKey", 6, 512, 512), "LavaNotSafe": ("LavaMaze", 7, 512, 512),
                         "LavaProof": ("LavaMaze", 7, 512, 512), "CrossingBarrier": ("SimpleCrossing", 7, 512, 512),
                         "CartpolePoleLengthIncrease": (None, None, 2000, 2000)},
                  n_envs=2, eval_every=512, eval_episodes=1, max_episode_steps=40,
                  agent_kwargs={"n_steps": 64, "batch_size": 64, "n_epochs": 1}, seeds=(0,)),
    "small": dict(tasks={"DoorKeyChange": ("TwoKeyDoorKey", 6, 400_000, 200_000),
                         "LavaNotSafe": ("LavaShortcutMaze", 6, 50_000, 150_000),
                         "LavaProof": ("LavaShortcutMaze", 6, 100_000, 150_000),
                         "CrossingBarrier": ("SimpleCrossing", 7, 150_000, 150_000),
                         "CartpoleBalancePoleLengthIncrease": (None, None, 300_000, 250_000)},
                  n_envs=4, eval_every=25_000, eval_episodes=5, agent_kwargs={"n_steps": 512},
                  seeds=(0, 1, 2, 3, 4)),
    "paper": dict(tasks={"DoorKeyChange": ("TwoKeyDoorKey", 8, 5_000_000, 3_000_000),
                         "LavaNotSafe": ("LavaMaze", 9, 500_000, 5_000_000),
                         "LavaProof": ("LavaMaze", 9, 5_000_000, 2_000_000),
                         "CrossingBarrier": ("SimpleCrossing", 9, 2_000_000, 3_000_000),
                         "WalkerThighIncrease": (None, None, 10_000_000, 10_000_000)},
                  n_envs=5, eval_every=100_000, eval_episodes=10, agent_kwargs={}, seeds=tuple(range(10))),
}
# dm_control episodes are 1,000 steps: fewer evaluation episodes; the walker's own setup. At smoke only the
# injection's evaluation (eval_every 0): a periodic one would fall only where SB3 overshoots the 4,000-step budget
# (32 rollouts of 2 x 64 = 4,096 steps), two more 1,000-step episodes: without them a run takes 0.65x the CPU.
_CONTROL_OVERRIDES = {
    "smoke": {"eval_every": 0, "max_episode_steps": None}, "small": {"eval_every": 50_000, "eval_episodes": 2},
    "paper": {"n_envs": 10, "eval_episodes": 5, "seeds": tuple(range(5))},
}
LEGACY_CONTROL = ("re3-legacy", "DoorKeyChange")  # the original's reward timing, at small scale


def exploration_sweep(scale: str) -> list[RunSpec]:
    """Chapter 4's study, seed-major (every agent and task at seed 0 first), so a partial sweep is balanced.

    At ``small`` it adds the legacy control: RE3 with the original study's reward timing on DoorKeyChange.
    """
    from otta_lib.agents.exploration import agent_names
    from otta_lib.experiments.spec import CONTROL_NOVELTIES

    preset = dict(_EXPLORATION[scale])
    tasks, seeds = preset.pop("tasks"), preset.pop("seeds")
    specs = []
    for seed in range(max(max(seeds), max(_CONTROL_OVERRIDES[scale].get("seeds", seeds))) + 1):
        for novelty, (env, size, pre, post) in tasks.items():
            settings = {**preset, **_CONTROL_OVERRIDES[scale]} if novelty in CONTROL_NOVELTIES else dict(preset)
            if seed not in settings.pop("seeds", seeds):
                continue
            agents = agent_names() + ([LEGACY_CONTROL[0]] if scale == "small" and novelty == LEGACY_CONTROL[1]
                                      else [])
            specs += [RunSpec(experiment="exploration", novelty=novelty, env=env, size=size, agent=agent,
                              seed=seed, scale=scale, pre_steps=pre, post_steps=post, **settings)
                      for agent in agents]
    return specs


# Chapter 5: DreamerV3 with uniform replay, with Curious Replay, and DOPS, through a NovGrid novelty and a dm_control
# physics novelty in both directions (the thesis: walker thigh 0.175 <-> 0.3, quadruped torso density 1000 <-> 2000,
# NovGrid DoorKeyChange and CrossingBarrier; 5 seeds). Every agent's Dreamer takes the scale's preset (``small``:
# learning rates x10 and train ratio 32, issue 33's pilot; otta_lib.agents.dreamer.config.V3_SMALL), so the three
# differ only in replay and in the actor/critic split. ``small`` is sized from that pilot (data/pilots/dreamer-small):
# DreamerV3 small reached 95% of PPO's return on DoorKey-6x6 at 106k, 119k and 150k env steps (3 of 3 seeds; 6x6 is
# the smallest TwoKeyDoorKey) at ~28-30 CPU-min per 100k steps, so DoorKeyChange gets 200k before the injection (a
# third more than the slowest seed needed, so that the source has converged when the novelty comes) and 200k after
# it, the thesis's own NovGrid adaptation budget: with 100k after it the sweep's first run (DreamerV3 seed 0, which
# learnt the source by 120.7k) was still adapting at the end (last-100 return 0.32, evaluation 0.57 at +100k;
# data/pilots/dops-adaptation-budget), so "adapts faster" would have compared runs of which none re-converged.
# ~115 CPU-min a run, ~29 core-hours for 3 agents x 5 seeds, over the issue's ~12 -- the price of a source the
# baseline learns and an adaptation it can finish. On cartpole balance the same Dreamer
# had not reached PPO's bar in 120k steps (2 of 2 seeds, returns ~550 and rising), so the pole-length pair is not
# in ``small`` until a candidate learns its source: a novelty on a source the baseline never learnt would measure
# nothing. ``smoke`` runs both kinds (CI plumbing); ``paper`` is the thesis's tasks and adaptation budgets (100k RWRL,
# 200k NovGrid), its source phase "until convergence, which required no more than 2 million environment steps in
# the RWRL experiments and no more than 5 million in the NovGrid experiments" made those fixed budgets, and one
# env (the thesis does not say how many; Algorithm 5.1 collects from one). ``smoke`` trains at ratio 8, not the
# Dreamer smoke preset's 32: its nine runs are CI's plumbing check (the draft notebook's fixture, the resume
# tests), and at 32 they were its longest fixture (500 of 1,283 s on 2 workers); a dm_control episode is 1,000
# steps whatever the preset, so the cartpole budgets cannot shrink instead.
_DOPS = {
    "smoke": dict(tasks={"DoorKeyChange": ("TwoKeyDoorKey", 6, 768, 768),
                         "CartpoleBalancePoleLengthIncrease": (None, None, 2000, 2000),
                         "CartpoleBalancePoleLengthDecrease": (None, None, 2000, 2000)},
                  n_envs=2, eval_every=0, eval_episodes=1, max_episode_steps=None, seeds=(0,),
                  agent_kwargs={"train_ratio": 8.0}),
    "small": dict(tasks={"DoorKeyChange": ("TwoKeyDoorKey", 6, 200_000, 200_000)},
                  n_envs=3, eval_every=25_000, eval_episodes=5, max_episode_steps=None, seeds=(0, 1, 2, 3, 4)),
    "paper": dict(tasks={"WalkerThighDecrease": (None, None, 2_000_000, 100_000),
                         "WalkerThighIncrease": (None, None, 2_000_000, 100_000),
                         "QuadrupedTorsoDensityIncrease": (None, None, 2_000_000, 100_000),
                         "QuadrupedTorsoDensityDecrease": (None, None, 2_000_000, 100_000),
                         "DoorKeyChange": ("TwoKeyDoorKey", 8, 5_000_000, 200_000),
                         "CrossingBarrier": ("SimpleCrossing", 9, 5_000_000, 200_000)},
                  n_envs=1, eval_every=50_000, eval_episodes=10, max_episode_steps=None, seeds=tuple(range(5))),
}
DOPS_AGENTS = ("dreamerv3", "dreamerv3-cr", "dops")


def dops_sweep(scale: str) -> list[RunSpec]:
    """Chapter 5's study, seed-major: the three replay schemes of :data:`DOPS_AGENTS` on every task of the scale."""
    preset = dict(_DOPS[scale])
    tasks, seeds = preset.pop("tasks"), preset.pop("seeds")
    agent_kwargs = {"preset": scale, **preset.pop("agent_kwargs", {})}
    return [RunSpec(experiment="dops", novelty=novelty, env=env, size=size, agent=agent, seed=seed, scale=scale,
                    pre_steps=pre, post_steps=post, agent_kwargs=agent_kwargs, **preset)
            for seed in seeds for novelty, (env, size, pre, post) in tasks.items() for agent in DOPS_AGENTS]


EXPERIMENTS = {"novgrid": novgrid_sweep, "worldcloner": worldcloner_sweep, "exploration": exploration_sweep,
               "dops": dops_sweep,
               # Chapter 4's β calibration: otta_lib.experiments.calibration, imported when the sweep is built
               "exploration-calibration": lambda scale: __import__(
                   "otta_lib.experiments.calibration", fromlist=["calibration_sweep"]).calibration_sweep(scale)}


def sweep(experiment: str, scale: str, seeds=None, agents=None, envs=None) -> list[RunSpec]:
    """The preset sweep of ``experiment`` at ``scale``, optionally narrowed (or re-seeded) by the filters.

    ``seeds`` replaces the preset's seeds; ``agents`` and ``envs`` (novelty names) keep only matching specs.
    """
    if experiment not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {experiment!r}; allowed: {sorted(EXPERIMENTS)}")
    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; allowed: {list(SCALES)}")
    specs = EXPERIMENTS[experiment](scale)
    for name, given in (("seeds", seeds), ("agents", agents), ("envs", envs)):
        if given is not None and not list(given):
            raise ValueError(f"{name} is empty: give at least one, or leave it out for the preset's")
    if seeds is not None:
        seeds = list(dict.fromkeys(seeds))  # a repeated seed is one run, not two racing for one file
        template = {(s.novelty, s.env, s.agent): s for s in specs}
        specs = [replace(t, seed=seed) for t in template.values() for seed in seeds]
    for name, plural, allowed in (("agent", "agents", agents), ("novelty", "novelties", envs)):
        if allowed is None:
            continue
        known = {getattr(s, name) for s in specs}
        unknown = set(allowed) - known
        if unknown:
            raise ValueError(f"unknown {plural} {sorted(unknown)} for {experiment}; allowed: {sorted(known)}")
        specs = [s for s in specs if getattr(s, name) in allowed]
    return specs
