"""Imagined rollouts: the real env's spaces, and -- with an exact model -- the real env's observations and rewards."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from otta_lib.agents.worldcloner.imagination import ImaginedEnv, model_state
from otta_lib.novgrid import make_novgrid_env


class LookupModel:
    """An exact model of the transitions it was shown (a stand-in for the rule model in these tests)."""

    def __init__(self):
        self.table = {}

    def update(self, state, action, next_state):
        self.table[(np.asarray(state).tobytes(), int(action))] = np.asarray(next_state)

    def predict(self, state, action):
        return self.table.get((np.asarray(state).tobytes(), int(action)))


def record(env, model, actions, seed):
    """Play ``actions`` in the real env, teaching the model; return the real observations and rewards."""
    env.reset(seed=seed)
    state, out = model_state(env.symbolic_features()), []
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a)
        nxt = model_state(env.symbolic_features(), terminated, reward > 0)
        model.update(state, a, nxt)
        out.append((obs["image"], reward, terminated))
        state = model_state(env.symbolic_features())
        if terminated or truncated:
            break
    return out


@pytest.mark.parametrize("novelty, size", [("DoorKeyChange", 6), ("LavaProof", 6)])
def test_an_exact_model_imagines_exactly_the_real_episode(novelty, size):
    real = make_novgrid_env(novelty, size=size, injection_episode=10**6)
    model = LookupModel()
    rng = np.random.default_rng(0)
    actions = [int(a) for a in rng.integers(0, 7, size=120)]
    expected = record(real, model, actions, seed=3)
    real.reset(seed=3)
    imagined = ImaginedEnv(real, model)
    imagined.add_start(real)
    obs, info = imagined.reset(seed=0)
    assert info["imagined"] and imagined.observation_space.contains(obs)
    for a, (image, reward, terminated) in zip(actions, expected):
        obs, r, term, trunc, info = imagined.step(a)
        assert np.array_equal(obs["image"], image) and r == pytest.approx(reward) and term == terminated
        if term:
            break


def test_an_unknown_transition_ends_the_imagined_episode():
    real = make_novgrid_env("DoorKeyChange", size=6, injection_episode=10**6)
    real.reset(seed=0)
    imagined = ImaginedEnv(real, LookupModel())
    imagined.add_start(real)
    imagined.reset(seed=0)
    *_, terminated, truncated, info = imagined.step(2)
    assert truncated and not terminated and info["unknown_transition"]


def test_imagined_env_has_the_real_spaces_and_passes_the_checker():
    real = make_novgrid_env("DoorKeyChange", size=6, injection_episode=10**6)
    model = LookupModel()
    for action in range(7):  # every first step from the start state is known, as the checker takes one
        record(real, model, [action], seed=0)
    real.reset(seed=0)
    imagined = ImaginedEnv(real, model)
    imagined.add_start(real)
    assert imagined.observation_space == real.observation_space and imagined.action_space == real.action_space
    check_env(imagined, skip_render_check=True)


def test_no_start_state_is_a_clear_error():
    real = make_novgrid_env("DoorKeyChange", size=6, injection_episode=10**6)
    with pytest.raises(RuntimeError, match="no start states"):
        ImaginedEnv(real, LookupModel()).reset(seed=0)
