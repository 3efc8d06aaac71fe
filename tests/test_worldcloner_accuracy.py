"""The rule learner's accuracy curve on the Empty env."""

import math

import pytest

from otta_lib.agents.worldcloner.accuracy import accuracy_curve, steps_to_accuracy
from otta_lib.novgrid import make_novgrid_env


def empty_env(size=5):
    # Empty's step semantics stay MiniGrid's: the novelty is never injected
    return make_novgrid_env("ForwardMovementSpeed", "Empty", size, injection_episode=10**9)


def test_the_rules_learn_the_empty_env_from_random_play():
    curve = accuracy_curve(empty_env(), train_steps=3000, validate_every=500, validation_steps=500)
    assert list(curve.columns) == ["env_step", "accuracy", "unknown", "rules"]
    assert curve["env_step"].tolist() == [500, 1000, 1500, 2000, 2500, 3000]
    assert curve["accuracy"].iloc[0] < curve["accuracy"].iloc[-1] and curve["accuracy"].iloc[-1] >= 0.95
    assert steps_to_accuracy(curve, 0.95) <= 3000 and math.isnan(steps_to_accuracy(curve, 1.01))


def test_same_seed_same_curve():
    a = accuracy_curve(empty_env(), train_steps=600, validate_every=200, validation_steps=200, seed=3)
    b = accuracy_curve(empty_env(), train_steps=600, validate_every=200, validation_steps=200, seed=3)
    assert a.equals(b)


@pytest.mark.parametrize("kwargs", [{"train_steps": 0}, {"validate_every": -1}, {"validation_steps": 2.5}])
def test_bad_arguments_are_refused(kwargs):
    with pytest.raises(ValueError, match="must be a positive int"):
        accuracy_curve(empty_env(), **kwargs)
