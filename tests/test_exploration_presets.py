"""Chapter 4's sweep: every agent on every study task at every scale, seed-major, with the legacy control."""

from collections import Counter

import pytest

from otta_lib.agents.exploration import agent_names
from otta_lib.experiments.presets import LEGACY_CONTROL, sweep
from otta_lib.experiments.spec import RunSpec

GRID_TASKS = {"DoorKeyChange", "LavaNotSafe", "LavaProof", "CrossingBarrier"}
# the continuous task per scale: the thesis's walker at paper; cartpole balance at small (swing-up learned nothing
# there); swing-up at smoke, where nothing learns
CONTINUOUS = {"smoke": "CartpolePoleLengthIncrease", "small": "CartpoleBalancePoleLengthIncrease",
              "paper": "WalkerThighIncrease"}


@pytest.mark.parametrize("scale", ["smoke", "small", "paper"])
def test_every_agent_runs_every_task(scale):
    specs = sweep("exploration", scale)
    continuous = CONTINUOUS[scale]
    assert {s.novelty for s in specs} == GRID_TASKS | {continuous}
    cells = Counter((s.novelty, s.agent) for s in specs)
    for novelty in GRID_TASKS | {continuous}:
        seeds = {cells[(novelty, a)] for a in agent_names()}
        assert len(seeds) == 1, f"{novelty}: unequal seeds per agent {seeds}"
        assert seeds.pop() >= (5 if scale != "smoke" else 1)
    assert len({s.run_id for s in specs}) == len(specs)


def test_small_adds_the_legacy_control_and_is_seed_major():
    specs = sweep("exploration", "small")
    legacy = [s for s in specs if s.agent == LEGACY_CONTROL[0]]
    assert {s.novelty for s in legacy} == {LEGACY_CONTROL[1]} and len(legacy) == 5
    seeds = [s.seed for s in specs]
    assert seeds == sorted(seeds)  # a sweep cut short has every agent and task at its first seeds


def test_paper_is_the_appendix_setup():
    specs = {s.novelty: s for s in sweep("exploration", "paper")}
    assert (specs["DoorKeyChange"].size, specs["DoorKeyChange"].pre_steps, specs["DoorKeyChange"].post_steps) == \
        (8, 5_000_000, 3_000_000)
    assert (specs["WalkerThighIncrease"].pre_steps, specs["WalkerThighIncrease"].n_envs) == (10_000_000, 10)
    assert len({s.seed for s in sweep("exploration", "paper") if s.novelty == "DoorKeyChange"}) == 10


def test_subset_selection_and_control_specs():
    specs = sweep("exploration", "small", agents=["ppo", "re3"], envs=[CONTINUOUS["small"]], seeds=[7])
    assert {(s.agent, s.seed) for s in specs} == {("ppo", 7), ("re3", 7)}
    assert all(s.is_control and s.size is None and s.env_id == f"NovControl/{CONTINUOUS['small']}-v0"
               for s in specs)
    with pytest.raises(ValueError, match="WorldCloner needs a symbolic grid state"):
        RunSpec("x", "WalkerThighIncrease", None, 10, 10, agent="worldcloner")
    with pytest.raises(ValueError, match="dm_control episodes have a fixed time limit"):
        RunSpec("x", "CartpolePoleLengthIncrease", None, 10, 10, max_episode_steps=5)


def test_smoke_control_task_has_finished_training_episodes_in_both_phases():
    """dm_control episodes have a fixed length: the injection must fall where every sub-env's episode ends, and
    the target phase must hold at least one whole episode per sub-env, or its metrics have no episode to read."""
    from otta_lib.control.registry import make_control_env

    spec = next(s for s in sweep("exploration", "smoke") if s.is_control)
    env = make_control_env(spec.novelty)
    env.reset(seed=0)
    length, done = 0, False
    while not done:
        *_, terminated, truncated, _ = env.step(env.action_space.sample())
        length, done = length + 1, terminated or truncated
    env.close()
    per_round = spec.n_envs * length
    assert spec.pre_steps % per_round == 0, (spec.pre_steps, per_round)
    assert spec.post_steps >= per_round, (spec.post_steps, per_round)
