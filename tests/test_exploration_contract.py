"""The :class:`IntrinsicReward` contract, for every registered intrinsic-reward method and both action kinds.

Each method's own maths (its formula, its memory across episode ends, its losses) is tested in its own file;
this file checks what every method promises the agent: a finite float32 (T, N) reward of the right sign, the same
rewards for the same seed and different ones for another, training only through the module's own generators (the
global RNGs PPO draws from never move), and a clear error for a negative β.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from otta_lib.agents.exploration import METHODS
from rollouts import KINDS, make_rollout, spaces

torch.set_num_threads(1)

INTRINSIC = [name for name, method in METHODS.items() if method.module is not None]
ENDS = [(5, 0), (5, 1), (11, 0)]  # episode ends inside the rollout: episodic methods reset their memory there
# NGU's 1/(sqrt(Σ K) + c) is positive by construction; GIRL's reconstruction error and RE3's and RISE's k-NN
# distances are zero only for exact duplicates, which the random rollouts never contain, so a zero there means
# the reward was not computed (a dropped or masked transition), not an unlucky sample.
STRICTLY_POSITIVE = {"ngu", "girl", "rise", "re3"}


def make(name, kind, seed=0):
    method = METHODS[name]
    return method.module_class(*spaces(kind), method.make_config(), seed)


def rewards_over_two_rollouts(name, kind, seed):
    """Rewards of rollout 0, then of rollout 1 after training on rollout 0."""
    module = make(name, kind, seed)
    first_rollout, second_rollout = (make_rollout(kind, seed=s, ends=ENDS) for s in (0, 1))
    first = module.compute(first_rollout)
    module.update(first_rollout)
    return first, module.compute(second_rollout)


def test_every_method_but_ppo_and_noisynets_has_an_intrinsic_module():
    assert sorted(INTRINSIC) == sorted(set(METHODS) - {"ppo", "noisynets"})


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", INTRINSIC)
def test_reward_is_finite_float32_of_the_rollout_shape_and_sign(name, kind):
    for reward in rewards_over_two_rollouts(name, kind, seed=0):
        assert reward.shape == (16, 2) and reward.dtype == np.float32 and np.isfinite(reward).all()
        assert reward.std() > 0
        if name == "diayn":  # log q(z|s') − log p(z) with p uniform: at most log n_skills
            assert (reward <= np.log(METHODS[name].make_config().n_skills) + 1e-6).all()
        elif name in STRICTLY_POSITIVE:
            assert (reward > 0).all()
        else:  # prediction errors, distances and counts
            assert (reward >= 0).all()


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", INTRINSIC)
def test_same_seed_same_rewards_another_seed_others(name, kind):
    runs = [rewards_over_two_rollouts(name, kind, seed) for seed in (3, 3, 4)]
    for same, again in zip(runs[0], runs[1]):
        np.testing.assert_array_equal(same, again)
    assert not np.allclose(np.concatenate(runs[0]), np.concatenate(runs[2]))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", INTRINSIC)
def test_global_rngs_untouched(name, kind):
    torch_state, np_state = torch.random.get_rng_state(), np.random.get_state()
    rewards_over_two_rollouts(name, kind, seed=0)
    assert torch.equal(torch.random.get_rng_state(), torch_state)
    after = np.random.get_state()
    assert after[0] == np_state[0] and np.array_equal(after[1], np_state[1]) and after[2:] == np_state[2:]


@pytest.mark.parametrize("name", INTRINSIC)
def test_negative_beta_is_a_clear_error(name):
    with pytest.raises(ValueError, match=r"beta.*-0\.5"):
        METHODS[name].make_config(beta=-0.5)
