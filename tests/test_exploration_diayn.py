"""Online DIAYN: the skill observation, a discriminator that learns to tell skills apart, one log-softmax."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from otta_lib.agents.exploration.diayn import DIAYN, DIAYNConfig, SkillObservation
from otta_lib.agents.exploration.intrinsic import Rollout

N_SKILLS = 4


def _skill_rollout(rng, n_skills=N_SKILLS, t=64, n=2, state_dim=3):
    """A toy env where each skill z puts the agent near its own point in state space."""
    skills = rng.integers(n_skills, size=(t, n))
    centres = np.eye(n_skills, state_dim) * 3.0
    states = centres[skills] + 0.3 * rng.standard_normal((t, n, state_dim))
    obs = np.concatenate([states, np.eye(n_skills)[skills]], axis=-1).astype(np.float32)
    return Rollout(obs, rng.integers(2, size=(t, n)), obs, np.zeros((t, n), bool))


def _module(seed=0, **config):
    space = gym.spaces.Box(-np.inf, np.inf, (3 + N_SKILLS,), np.float32)
    return DIAYN(space, gym.spaces.Discrete(2), DIAYNConfig(n_skills=N_SKILLS, **config), seed)


def test_the_discriminator_learns_to_tell_skills_apart():
    rng = np.random.default_rng(0)
    module = _module(learning_rate=1e-2)
    test = _skill_rollout(rng)
    before = module.compute(test).mean()
    for _ in range(40):
        module.update(_skill_rollout(rng))
    after = module.compute(test)
    # r = log q(z|s) - log p(z): about 0 for a discriminator at chance, up to log(n_skills) when certain
    assert abs(before) < 0.5 and after.mean() > 0.8 * np.log(N_SKILLS)
    states, skills = module._split(test.flat("next_observations"))
    accuracy = (module.discriminator(states).argmax(1) == skills).float().mean()
    assert accuracy > 0.95


def test_log_softmax_is_applied_exactly_once():
    module = _module()
    obs = _skill_rollout(np.random.default_rng(1)).flat("next_observations")
    log_q = module.log_q(obs)
    # the reward's log q is a proper log-probability over skills ...
    states, _ = module._split(obs)
    all_log_q = torch.log_softmax(module.discriminator(states), 1)
    assert torch.allclose(all_log_q.exp().sum(1), torch.ones(len(obs)))
    assert torch.allclose(log_q, all_log_q.gather(1, module._split(obs)[1][:, None])[:, 0])
    # ... and the discriminator's loss is its negative mean: a softmax before the cross-entropy would break this
    assert torch.allclose(module.loss(obs), -log_q.mean())


def test_skill_observation_draws_a_skill_per_episode_from_its_own_generator():
    from otta_lib.agents.ppo import flat_image_wrappers
    from otta_lib.novgrid import make_novgrid_env

    def make():
        env = make_novgrid_env("DoorKeyChange", size=6, injection_step=10**6)
        for wrapper in flat_image_wrappers():
            env = wrapper(env)
        return SkillObservation(env, N_SKILLS)

    env, bare = make(), make()
    obs, info = env.reset(seed=3)
    bare_obs, _ = bare.env.reset(seed=3)
    assert obs.shape == (147 + N_SKILLS,) and env.observation_space.contains(obs)
    assert np.array_equal(obs[:147], bare_obs)          # the env's own randomness (layout) is untouched
    assert obs[147:].sum() == 1 and obs[147 + info["skill"]] == 1
    skills = [env.reset()[1]["skill"] for _ in range(40)]
    assert len(set(skills)) == N_SKILLS                   # a new skill each episode
    again = make()
    again.reset(seed=3)
    assert [again.reset()[1]["skill"] for _ in range(40)] == skills  # seeded


def test_bad_input():
    with pytest.raises(ValueError, match="n_skills must be >= 2"):
        DIAYNConfig(n_skills=1)
    with pytest.raises(ValueError, match="beta must be a finite number >= 0"):
        DIAYNConfig(beta=-1.0)
    with pytest.raises(ValueError, match="needs observations with the 4-dim skill appended"):
        DIAYN(gym.spaces.Box(0, 1, (3,)), gym.spaces.Discrete(2), DIAYNConfig(n_skills=4), 0)
