"""NovControl envs can be pickled and deep-copied, as NovGrid's can: a copy steps exactly as the original would,
before the first reset, mid-episode, and across the injection (whose physics the copy rebuilds)."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

from otta_lib.control import NOVELTIES, make_control_env
from otta_lib.schedule import InjectionPoint
from otta_lib.vector import SB3VecNoveltyInjection

SHORT = {"walker": 0.1, "quadruped": 0.08, "cartpole": 0.05}  # a handful of control steps per episode
ONE_PER_DOMAIN = ["WalkerThighIncrease", "QuadrupedTorsoDensityIncrease", "CartpolePoleLengthIncrease"]
COPIERS = {"pickle": lambda env: pickle.loads(pickle.dumps(env)), "deepcopy": copy.deepcopy}


def env_of(name):
    # the injection after one episode: the second reset rebuilds the physics from the edited MJCF
    return make_control_env(name, InjectionPoint(episode=1), time_limit=SHORT[NOVELTIES[name].domain])


def step_both(env, twin, steps, seed=7) -> bool:
    """Step both with the same ``steps`` random actions (or to the episode's end); every result must be equal.
    Returns whether the episode ended."""
    rng = np.random.default_rng(seed)
    for t in range(steps):
        action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        ours, theirs = env.step(action), twin.step(action)
        assert data_equivalence(ours, theirs), f"step {t} after the copy differs: {ours} vs {theirs}"
        if ours[2] or ours[3]:
            return True
    return False


@pytest.mark.parametrize("copier", COPIERS.values(), ids=COPIERS.keys())
@pytest.mark.parametrize("name", ONE_PER_DOMAIN)
def test_a_copy_steps_identically(name, copier):
    unused = env_of(name)
    fresh = copier(unused)  # before any reset
    assert data_equivalence(unused.reset(seed=3), fresh.reset(seed=3))
    step_both(unused, fresh, steps=2)
    env = env_of(name)
    env.reset(seed=4)
    env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    mid = copier(env)  # mid-episode in the source phase: physics state, step count, RNGs travel with the copy
    assert env.phase == mid.phase == 0
    assert step_both(env, mid, steps=1000), "the short episode did not end"
    assert data_equivalence(env.reset(seed=5), mid.reset(seed=5))
    assert env.phase == mid.phase == 1  # the injection after one episode: both rebuilt the edited physics
    step_both(env, mid, steps=2)
    post = copier(env)  # mid-episode in the new phase's physics
    assert post.novelty_value == env.novelty_value != env.novelty.values[0]
    np.testing.assert_array_equal(post.physics.get_state(), env.physics.get_state())
    assert step_both(env, post, steps=1000)
    assert data_equivalence(env.reset(seed=6), post.reset(seed=6))
    for e in (unused, env, fresh, mid, post):
        e.close()


def test_a_vector_env_of_them_can_be_pickled():
    from otta_lib.control.registry import make_control_sb3_vec_env

    venv = make_control_sb3_vec_env("CartpolePoleLengthIncrease", 2, injection_step=10)
    assert isinstance(venv, SB3VecNoveltyInjection)
    venv.seed(1)
    first = venv.reset()
    twin = pickle.loads(pickle.dumps(venv))
    actions = np.full((2, 1), 0.3, dtype=np.float32)
    for _ in range(3):
        assert data_equivalence(venv.step(actions), twin.step(actions))
    assert first.shape == (2, 5)
    venv.close()
    twin.close()
