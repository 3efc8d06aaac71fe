"""Injection exactness over vector envs: the injection point means the same with 1 or N environments, in
gymnasium's and stable-baselines3's dummy/sync and subprocess/async vector envs, episode- and step-based."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from minigrid.wrappers import ImgObsWrapper

import otta_lib  # noqa: F401
from otta_lib.novgrid import make_novgrid_env, make_novgrid_sb3_vec_env, make_novgrid_vec_env
from otta_lib.schedule import InjectionPoint, PhaseClock

NOVELTY, ENV, SIZE = "ImperviousToLava", "LavaMaze", 7  # random actions end episodes at varied lengths
MAX_STEPS = 12


def expected_phase(point: InjectionPoint, episode_index: int, steps_before: int) -> str:
    return "post" if point.reached(episode_index, steps_before) else "pre"


def run_sb3(venv, num_envs, steps, rng, check_obs):
    """Episodes as (global index, phase, steps before its start), numbered by start step then env index."""
    venv.seed(0)
    obs = venv.reset()
    episodes = [(i, p, 0) for i, p in enumerate(venv.get_attr("phase_name"))]
    for t in range(1, steps + 1):
        obs, _, dones, _ = venv.step(rng.integers(0, 7, size=num_envs))
        phases = venv.get_attr("phase_name")
        for i in np.flatnonzero(dones):
            episodes.append((len(episodes), phases[i], t * num_envs))
        if check_obs is not None:
            check_obs(obs)
    return episodes


def run_gym(venv, num_envs, steps, rng, check_obs):
    obs, _ = venv.reset(seed=0)
    episodes = [(i, p, 0) for i, p in enumerate(venv.get_attr("phase_name"))]
    resetting, transitions = np.zeros(num_envs, bool), 0
    for _ in range(steps):
        starting = np.flatnonzero(resetting)
        obs, _, term, trunc, _ = venv.step(rng.integers(0, 7, size=num_envs))
        phases = venv.get_attr("phase_name")
        for i in starting:  # NEXT_STEP autoreset: these sub-envs started a new episode in this step
            episodes.append((len(episodes), phases[i], transitions))
        transitions += num_envs - len(starting)
        resetting = term | trunc
        if check_obs is not None:
            check_obs(obs)
    return episodes


def assert_schedule_followed(episodes, point):
    assert any(p == "pre" for _, p, _ in episodes) and any(p == "post" for _, p, _ in episodes)
    for index, phase, steps_before in episodes:
        assert phase == expected_phase(point, index, steps_before), (index, phase, steps_before)


POINTS = [InjectionPoint(episode=9), InjectionPoint(step=90), InjectionPoint(episode=2)]


@pytest.mark.parametrize("point", POINTS, ids=str)
@pytest.mark.parametrize("num_envs", [1, 4])
def test_sb3_dummy_vec_env(point, num_envs):
    venv = make_novgrid_sb3_vec_env(NOVELTY, num_envs, ENV, SIZE, injection=point, max_steps=MAX_STEPS,
                                    wrappers=[ImgObsWrapper])  # SB3 takes no Text space: the image only
    envs = venv.venv.envs

    def check_obs(obs):  # never the old task's first observation: the batch is each sub-env's current view
        for i, env in enumerate(envs):
            assert np.array_equal(obs[i], env.unwrapped.gen_obs()["image"])

    assert_schedule_followed(run_sb3(venv, num_envs, 200, np.random.default_rng(1), check_obs), point)


@pytest.mark.parametrize("point", POINTS, ids=str)
@pytest.mark.parametrize("num_envs", [1, 4])
def test_gymnasium_sync_vector_env(point, num_envs):
    venv = make_novgrid_vec_env(NOVELTY, num_envs, ENV, SIZE, injection=point, max_steps=MAX_STEPS)
    envs = venv.env.envs

    def check_obs(obs):
        for i, env in enumerate(envs):
            assert np.array_equal(obs["image"][i], env.unwrapped.gen_obs()["image"])

    assert_schedule_followed(run_gym(venv, num_envs, 200, np.random.default_rng(1), check_obs), point)


def test_subprocess_and_dummy_give_identical_results():
    point = InjectionPoint(episode=9)
    runs = []
    for subprocess in (False, True):
        venv = make_novgrid_sb3_vec_env(NOVELTY, 3, ENV, SIZE, injection=point, max_steps=MAX_STEPS,
                                        subprocess=subprocess, wrappers=[ImgObsWrapper])
        runs.append(run_sb3(venv, 3, 80, np.random.default_rng(2), None))
        venv.close()
    assert runs[0] == runs[1]
    assert_schedule_followed(runs[0], point)


def test_gymnasium_async_matches_sync_and_make_vec_uses_the_global_clock():
    point = InjectionPoint(step=60)
    sync = make_novgrid_vec_env(NOVELTY, 3, ENV, SIZE, injection=point, max_steps=MAX_STEPS)
    asyn = make_novgrid_vec_env(NOVELTY, 3, ENV, SIZE, injection=point, max_steps=MAX_STEPS,
                                vectorization_mode="async")
    made = gym.make_vec(f"NovGrid/{NOVELTY}-{SIZE}x{SIZE}-v0", num_envs=3, injection_step=60, max_steps=MAX_STEPS)
    runs = [run_gym(v, 3, 80, np.random.default_rng(3), None) for v in (sync, asyn, made)]
    asyn.close()
    assert runs[0] == runs[1] == runs[2]
    assert_schedule_followed(runs[0], point)


@pytest.mark.parametrize("point", POINTS, ids=str)
def test_single_env_counts_the_same_way(point):
    env = make_novgrid_env(NOVELTY, ENV, SIZE, injection=point, max_steps=MAX_STEPS)
    rng, episodes, steps = np.random.default_rng(4), [], 0
    _, info = env.reset(seed=0)
    episodes.append((0, info["phase"], 0))
    for _ in range(150):
        *_, term, trunc, _ = env.step(int(rng.integers(7)))
        steps += 1
        if term or trunc:
            _, info = env.reset()
            episodes.append((len(episodes), info["phase"], steps))
    assert_schedule_followed(episodes, point)


def test_phase_clock_advances_in_schedule_order():
    clock = PhaseClock([InjectionPoint(episode=2), InjectionPoint(step=10)])
    phases = []
    for _ in range(5):
        phases.append(clock.start_episode())
        clock.record_steps(4)
    assert phases == [0, 0, 1, 2, 2]  # the step point is reached at 12 steps, in the fourth episode
    assert clock.num_phases == 3


def test_sub_envs_with_different_schedules_are_refused():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from otta_lib.vector import SB3VecNoveltyInjection
    fns = [lambda k=k: ImgObsWrapper(make_novgrid_env(NOVELTY, ENV, SIZE, injection_episode=k)) for k in (1, 2)]
    with pytest.raises(ValueError, match="disagree on their injection schedule"):
        SB3VecNoveltyInjection(DummyVecEnv(fns))
