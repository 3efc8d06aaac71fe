"""Every registered NovGrid id meets the environment contract MiniGrid's own test suite holds its envs to.

MiniGrid (``tests/test_envs.py``) checks each of its registered envs for: gymnasium's ``check_env`` with no
unexpected warning; a seeded rollout that two copies reproduce step for step, with every observation inside the
observation space; every declared render mode; the agent's point-of-view render; ``agent_sees`` agreeing with the
observation; truncation after exactly ``max_steps`` steps; pickling; the same grid from the same seed, the agent
inside the grid, observations that survive an encode/decode round trip, rewards inside ``reward_range``; and sync
vectorisation. These tests run the same checks -- written for this repository, not copied -- on every NovGrid id,
once with every episode in the source task (``pre``) and once with every episode in the target task (``post``),
plus a rollout that crosses the injection point.

Rollouts are short (tens of steps) so that the whole file runs in well under two minutes.
"""

from __future__ import annotations

import copy
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence
from minigrid.core.grid import Grid
from minigrid.core.world_object import Goal

import otta_lib  # noqa: F401  (registers the ids)
from otta_lib.novgrid import NoveltyInjection, registered_ids

IDS = registered_ids()
# Every episode in one phase: the injection point is never reached (pre) or reached before the first episode (post).
PHASES = {"pre": {"injection_episode": 10**9}, "post": {"injection_episode": 0}}
CASES = [pytest.param(env_id, phase, id=f"{env_id}-{phase}") for env_id in IDS for phase in PHASES]
SEED = 0
NUM_STEPS = 40

# check_env warnings that are expected here. The checker is run on the NoveltyInjection wrapper on purpose -- the
# wrapper, not the bare MiniGrid env, is what a NovGrid id is -- and the checker warns whenever it is given one.
ALLOWED_WARNINGS = ("is different from the unwrapped version",)


def make(env_id: str, phase: str, **kwargs) -> gym.Env:
    return gym.make(env_id, disable_env_checker=True, **PHASES[phase], **kwargs)


def novelty_wrapper(env: gym.Env) -> NoveltyInjection:
    while not isinstance(env, NoveltyInjection):
        env = env.env
    return env


def goal_position(base) -> tuple[int, int]:
    goals = [(x, y) for y in range(base.grid.height) for x in range(base.grid.width)
             if isinstance(base.grid.get(x, y), Goal)]
    assert len(goals) == 1, f"expected one goal, found {goals}"
    return goals[0]


def test_every_novelty_is_covered():
    assert len(IDS) == len(set(IDS)) > 0
    assert all(env_id.startswith("NovGrid/") for env_id in IDS)


@pytest.mark.parametrize("env_id,phase", CASES)
def test_check_env(env_id, phase):
    env = novelty_wrapper(make(env_id, phase))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # Render modes are checked below without "human", which opens a window (MiniGrid's tests skip it too).
        check_env(env, skip_render_check=True)
    unexpected = [str(w.message) for w in caught
                  if not any(allowed in str(w.message) for allowed in ALLOWED_WARNINGS)]
    assert not unexpected, f"unexpected check_env warnings: {unexpected}"
    _, info = env.reset(seed=SEED)
    assert info["phase"] == phase
    env.close()


@pytest.mark.parametrize("env_id,phase", CASES)
def test_passive_env_checker_is_silent(env_id, phase):
    # gym.make's default PassiveEnvChecker inspects the first reset and step of every env a user makes.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make(env_id, **PHASES[phase])
        env.reset(seed=SEED)
        env.step(env.action_space.sample())
    assert not [str(w.message) for w in caught]
    env.close()


def _rollout_pair(env_1, env_2, num_steps, reset_seed):
    """Step two envs with the same seeded actions; assert they agree on everything at every step."""
    assert data_equivalence(env_1.reset(seed=SEED), env_2.reset(seed=SEED))
    env_1.action_space.seed(SEED)
    phases = []
    for t in range(num_steps):
        action = env_1.action_space.sample()
        step_1, step_2 = env_1.step(action), env_2.step(action)
        assert data_equivalence(step_1, step_2), f"step {t}: {step_1[1:]} != {step_2[1:]}"
        assert env_1.observation_space.contains(step_1[0]), f"step {t}: observation outside the observation space"
        phases.append(step_1[4]["phase"])
        if step_1[2] or step_1[3]:
            reset_1, reset_2 = env_1.reset(seed=reset_seed), env_2.reset(seed=reset_seed)
            assert data_equivalence(reset_1, reset_2), f"reset after step {t} differs"
            assert env_1.observation_space.contains(reset_1[0])
    env_1.close()
    env_2.close()
    return phases


@pytest.mark.parametrize("env_id,phase", CASES)
def test_seeded_rollout_is_deterministic(env_id, phase):
    phases = _rollout_pair(make(env_id, phase), make(env_id, phase), NUM_STEPS, SEED)
    assert set(phases) == {phase}


@pytest.mark.parametrize("env_id", IDS)
def test_seeded_rollout_across_the_injection_is_deterministic(env_id):
    # Episodes of 8 steps with the novelty from the second one on: the rollout crosses the injection point, and
    # unseeded resets continue the seeded RNG, as in training.
    kwargs = {"injection_episode": 1, "max_steps": 8, "disable_env_checker": True}
    phases = _rollout_pair(gym.make(env_id, **kwargs), gym.make(env_id, **kwargs), 3 * 8, None)
    assert phases[0] == "pre" and phases[-1] == "post"


@pytest.mark.parametrize("env_id,phase", CASES)
def test_render_modes(env_id, phase):
    modes = [m for m in make(env_id, phase).metadata.get("render_modes", []) if m != "human"]
    assert modes, "no render mode besides human"
    for mode in modes:
        env = make(env_id, phase, render_mode=mode, tile_size=8)
        env.reset(seed=SEED)
        env.step(env.action_space.sample())
        frame = env.render()
        base = env.unwrapped
        assert frame.dtype == np.uint8 and frame.shape == (base.height * 8, base.width * 8, 3)
        env.close()


@pytest.mark.parametrize("env_id,phase", CASES)
def test_agent_pov_render(env_id, phase):
    env = make(env_id, phase, render_mode="rgb_array", agent_pov=True, tile_size=8)
    obs, _ = env.reset(seed=SEED)
    view = env.unwrapped.agent_view_size
    for _ in range(3):
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.shape == (view * 8, view * 8, 3)
        np.testing.assert_array_equal(frame, env.unwrapped.get_pov_render(8))
        env.step(env.action_space.sample())
    env.close()


@pytest.mark.parametrize("env_id,phase", CASES)
def test_agent_sees_agrees_with_the_observation(env_id, phase):
    env = make(env_id, phase)
    env.action_space.seed(SEED)
    obs, _ = env.reset(seed=SEED)
    goal = goal_position(env.unwrapped)
    for t in range(NUM_STEPS):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()
            goal = goal_position(env.unwrapped)
            continue
        seen, _ = Grid.decode(obs["image"])
        assert env.unwrapped.agent_sees(*goal) == (("green", "goal") in seen), f"step {t}"
    env.close()


@pytest.mark.parametrize("env_id,phase", CASES)
def test_max_steps_truncates_exactly(env_id, phase):
    max_steps = 12
    env = make(env_id, phase, max_steps=max_steps)
    env.action_space.seed(SEED)
    env.reset(seed=SEED)
    count = truncations = 0
    for _ in range(4 * max_steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        count += 1
        # Every command is one step, however many cells or inner steps a novelty makes of it.
        assert env.unwrapped.step_count == count
        assert truncated == (count == max_steps), f"truncated={truncated} after {count} of {max_steps} steps"
        if terminated or truncated:
            truncations += truncated
            env.reset()
            count = 0
    assert truncations >= 1
    env.close()


def _continue_identically(env, twin, steps=6):
    env.action_space.seed(SEED)
    for t in range(steps):
        action = env.action_space.sample()
        assert data_equivalence(env.step(action), twin.step(action)), f"step {t} after the copy differs"
    assert data_equivalence(env.reset(seed=SEED + 1), twin.reset(seed=SEED + 1))


@pytest.mark.parametrize("env_id,phase", CASES)
@pytest.mark.parametrize("copier", [lambda e: pickle.loads(pickle.dumps(e)), copy.deepcopy], ids=["pickle", "deepcopy"])
def test_copies_continue_identically(env_id, phase, copier):
    env = make(env_id, phase)
    fresh = copier(env)  # before any reset
    assert data_equivalence(env.reset(seed=SEED), fresh.reset(seed=SEED))
    _continue_identically(env, fresh)
    env.reset(seed=SEED)
    env.step(2)
    mid = copier(env)  # mid-episode: the phase's step chain and RNG state travel with the copy
    _continue_identically(env, mid)
    env.close()


@pytest.mark.parametrize("env_id,phase", CASES)
def test_rollout_invariants(env_id, phase):
    env = make(env_id, phase, max_steps=15, render_mode="rgb_array", tile_size=8)
    base = env.unwrapped
    for seed in (1337, 1338):
        env.reset(seed=seed)
        grid = base.grid.encode()
        env.reset(seed=seed)
        np.testing.assert_array_equal(grid, base.grid.encode(), err_msg=f"seed {seed} gave two grids")
    env.action_space.seed(SEED)
    env.reset(seed=SEED)
    episodes = 0
    while episodes < 2:
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert 0 <= base.agent_pos[0] < base.width and 0 <= base.agent_pos[1] < base.height
        seen, vis_mask = Grid.decode(obs["image"])
        np.testing.assert_array_equal(seen.encode(vis_mask=vis_mask), obs["image"])
        assert isinstance(base.pprint_grid(), str) and str(env)
        assert base.reward_range[0] <= reward <= base.reward_range[1]
        env.render()
        if terminated or truncated:
            episodes += 1
            env.reset()
    env.close()


@pytest.mark.parametrize("env_id,phase", CASES)
def test_vectorization(env_id, phase):
    sync = gym.vector.SyncVectorEnv([lambda: make(env_id, phase)] * 2)
    sync.reset(seed=SEED)
    sync.step(sync.action_space.sample())
    sync.close()
    vec = gym.make_vec(env_id, num_envs=2, **PHASES[phase])
    _, info = vec.reset(seed=SEED)
    assert list(info["phase"]) == [phase, phase]
    vec.step(vec.action_space.sample())
    vec.close()


@pytest.mark.parametrize("name", sorted(otta_lib.novgrid.NOVELTIES))
def test_every_novelty_says_what_changes(name):
    # Table 3.1 and the before/after captions print `change`; an empty one would be a blank cell
    change = otta_lib.novgrid.NOVELTIES[name].change
    assert "→" in change and all(side.strip() for side in change.split("→")), (name, change)
