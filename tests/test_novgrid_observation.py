"""The fast observation (:mod:`otta_lib.novgrid.observation`) is MiniGrid's ``gen_obs``, bit for bit.

- random states built cell by cell: every object kind, doors open / closed / locked, objects that override
  ``encode`` / ``see_behind`` (or are falsy), any carried object, any agent cell, direction, view size (larger
  than the grid too), non-square grids, ``see_through_walls`` both ways -- including the order of the objects'
  ``see_behind`` / ``encode`` calls;
- random-action rollouts of every registered NovGrid id, in its source phase and through its injection, at
  several view sizes and with ``see_through_walls``, comparing with ``MiniGridEnv.gen_obs`` at every step;
- a whole PPO smoke run gives the same episode table with and without the fast observation.
"""

from __future__ import annotations

import copy
import pickle
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
from minigrid.core.grid import Grid
from minigrid.core.world_object import Ball, Box, Door, Floor, Goal, Key, Lava, Wall, WorldObj
from minigrid.minigrid_env import MiniGridEnv

import otta_lib  # noqa: F401  (registers the ids)
from otta_lib.novgrid import KeyedDoor, make_base_env, novgrid_specs, observation
from otta_lib.novgrid.envs import BASE_ENVS


def assert_same_obs(fast: dict, ref: dict) -> None:
    assert fast.keys() == ref.keys() == {"image", "direction", "mission"}
    assert fast["image"].dtype == ref["image"].dtype == np.uint8
    assert fast["image"].shape == ref["image"].shape
    assert fast["image"].flags.c_contiguous and fast["image"].flags.writeable
    assert np.array_equal(fast["image"], ref["image"])
    assert fast["direction"] == ref["direction"] and fast["mission"] == ref["mission"]


# ---------------------------------------------------------------- random states, cell by cell

CALLS: list = []  # (kind, object id) of every see_behind / encode call on the logging objects below


class Glass(Wall):
    """A wall one can see through, with its own code."""

    def see_behind(self):
        CALLS.append(("see_behind", id(self)))
        return True

    def encode(self):
        CALLS.append(("encode", id(self)))
        return (11, 4, 3)


class Curtain(WorldObj):
    """An opaque object whose see-through state and code are its own."""

    def __init__(self, drawn: bool):
        super().__init__("box", "purple")
        self.drawn = drawn

    def see_behind(self):
        CALLS.append(("see_behind", id(self)))
        return not self.drawn

    def encode(self):
        CALLS.append(("encode", id(self)))
        return (7, 3, 9 if self.drawn else 8)


class Ghost(WorldObj):
    """A falsy object: MiniGrid's ``if cell and not cell.see_behind()`` and ``if self.carrying`` skip it."""

    def __init__(self):
        super().__init__("ball", "grey")

    def __bool__(self):
        return False

    def see_behind(self):
        return False

    def encode(self):
        return (6, 5, 1)


def random_object(rng):
    colors = ["red", "green", "blue", "purple", "yellow", "grey"]
    color = colors[rng.integers(len(colors))]
    locked = bool(rng.integers(2))
    open_ = not locked and bool(rng.integers(2))
    makers = [
        lambda: None, lambda: None, lambda: None, lambda: Wall(), lambda: Wall(), lambda: Floor(color),
        lambda: Lava(), lambda: Goal(), lambda: Key(color), lambda: Ball(color), lambda: Box(color, Key(color)),
        lambda: Door(color, is_open=open_, is_locked=locked),
        lambda: KeyedDoor(color, is_open=open_, is_locked=locked, key_colors=frozenset({"blue"})),
        lambda: Glass(), lambda: Curtain(bool(rng.integers(2))), lambda: Ghost(),
    ]
    return makers[rng.integers(len(makers))]()


def random_state(env, rng) -> None:
    width, height = int(rng.integers(3, 11)), int(rng.integers(3, 11))
    grid = Grid(width, height)
    for i in range(width * height):
        grid.grid[i] = random_object(rng)
    env.grid, env.width, env.height = grid, width, height
    env.agent_pos = (int(rng.integers(width)), int(rng.integers(height)))
    env.agent_dir = int(rng.integers(4))
    env.agent_view_size = int(rng.choice([3, 5, 7, 9, 11]))
    env.see_through_walls = bool(rng.random() < 0.25)
    carried = random_object(rng)
    env.carrying = None if isinstance(carried, (Wall, Door, Lava, Goal, Floor)) else carried


def test_random_states_match_minigrid_and_call_objects_alike():
    env = make_base_env("Empty", 5)
    env.reset(seed=0)
    assert observation.is_installed(env)
    rng = np.random.default_rng(0)
    seen_kinds = {"hidden": 0, "outside": 0, "open_door": 0, "locked_door": 0, "closed_door": 0, "carrying": 0}
    for _ in range(3000):
        random_state(env, rng)
        del CALLS[:]
        ref = MiniGridEnv.gen_obs(env)
        ref_calls = list(CALLS)
        del CALLS[:]
        fast = env.gen_obs()
        assert CALLS == ref_calls
        assert_same_obs(fast, ref)
        image = ref["image"]
        seen_kinds["hidden"] += bool((image == 0).all(axis=2).any())
        seen_kinds["outside"] += env.agent_view_size > min(env.grid.width, env.grid.height)
        for state, name in ((0, "open_door"), (1, "closed_door"), (2, "locked_door")):
            seen_kinds[name] += bool(((image[..., 0] == 4) & (image[..., 2] == state)).any())
        seen_kinds["carrying"] += env.carrying is not None
    assert min(seen_kinds.values()) > 100, seen_kinds


# ---------------------------------------------------------------- rollouts of every registered id

# (agent_view_size, see_through_walls) of each rollout; the seed is the rollout's index.
VIEWS = ((7, False), (3, False), (9, False), (5, True))
STEPS_PER_ROLLOUT = 400  # x 4 rollouts x 2 phases = 3200 steps per id
PHASES = {"pre": {"injection_episode": 10**9}, "post": {"injection_step": 20}}
CASES = [pytest.param(spec, phase, id=f"{spec.id}-{phase}") for spec in novgrid_specs() for phase in PHASES]


def test_every_base_env_gets_the_fast_observation():
    for name, (_, _, size_ok) in BASE_ENVS.items():
        env = make_base_env(name, min(s for s in range(3, 20) if size_ok(s)))
        assert observation.is_installed(env), name
        env.reset(seed=0)
        assert_same_obs(env.gen_obs(), MiniGridEnv.gen_obs(env))


@pytest.mark.parametrize("spec, phase", CASES)
def test_rollouts_match_minigrid(spec, phase):
    phases = set()
    for seed, (view, see_through) in enumerate(VIEWS):
        env = gym.make(spec.id, max_steps=80, agent_view_size=view, **PHASES[phase])
        base = env.unwrapped
        base.see_through_walls = see_through  # (LavaMaze and SimpleCrossing fix it in their constructor)
        assert observation.is_installed(base)
        rng = np.random.default_rng(seed)
        obs, info = env.reset(seed=seed)
        assert_same_obs(obs, MiniGridEnv.gen_obs(base))
        for _ in range(STEPS_PER_ROLLOUT):
            obs, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
            phases.add(info["phase"])
            ref = MiniGridEnv.gen_obs(base)
            assert_same_obs(obs, ref)  # what the step returned, through the NovGrid wrapper
            assert_same_obs(base.gen_obs(), ref)
            if terminated or truncated:
                obs, info = env.reset()
                assert_same_obs(obs, MiniGridEnv.gen_obs(base))
        env.close()
    assert phases == ({"pre"} if phase == "pre" else {"pre", "post"})


def test_copies_render_themselves():
    env = gym.make("NovGrid/DoorKeyChange-6x6-v0", injection_step=0)
    env.reset(seed=3)
    for twin in (copy.deepcopy(env), pickle.loads(pickle.dumps(env))):
        base = twin.unwrapped
        assert observation.is_installed(base) and base.gen_obs.env is base
        twin.step(0)
        assert base.agent_dir != env.unwrapped.agent_dir
        assert_same_obs(base.gen_obs(), MiniGridEnv.gen_obs(base))


def test_switched_off_or_overridden_envs_keep_minigrids_observation():
    class OwnObservation(type(make_base_env("Empty", 5))):
        def gen_obs_grid(self, agent_view_size=None):
            return super().gen_obs_grid(agent_view_size)

    assert not observation.is_installed(observation.install(OwnObservation(size=5)))
    plain = observation.uninstall(make_base_env("Empty", 5))
    assert not observation.is_installed(plain) and plain.gen_obs.__func__ is MiniGridEnv.gen_obs


# ---------------------------------------------------------------- a whole PPO run

def test_a_ppo_run_is_the_same_with_and_without_the_fast_observation(monkeypatch):
    """The smoke preset's LavaProof run: its episodes end at varied steps (the agent walks into lava), so a
    different observation -- a different action sampled anywhere -- shows in the table. (The DoorKeyChange smoke
    run would not do: every one of its episodes is truncated at 50 steps with return 0, whatever the agent sees.)
    """
    from otta_lib.experiments.presets import sweep
    from otta_lib.experiments.runner import train

    spec = replace(sweep("novgrid", "smoke")[0], novelty="LavaProof", env="LavaShortcutMaze", seed=3)
    calls = []
    fast = observation.fast_gen_obs

    def checked(env):
        obs = fast(env)
        calls.append(1)
        assert_same_obs(obs, MiniGridEnv.gen_obs(env))  # every observation the run renders, on its own states
        return obs

    monkeypatch.setattr(observation, "fast_gen_obs", checked)
    with_fast = train(spec, progress=False)
    assert len(calls) >= spec.total_steps  # the run did use it
    del calls[:]
    monkeypatch.setattr(observation, "install", lambda env: env)  # make_base_env builds MiniGrid's own
    without = train(spec, progress=False)
    assert not calls
    train_rows = with_fast[~with_fast["eval"]]
    assert set(train_rows["phase"]) == {"pre", "post"}
    assert train_rows["length"].nunique() > 5 and train_rows["ret"].nunique() > 2  # the table can tell
    pd.testing.assert_frame_equal(with_fast.drop(columns="wall_s"), without.drop(columns="wall_s"), check_exact=True)
