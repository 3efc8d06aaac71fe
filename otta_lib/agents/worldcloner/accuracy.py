"""The rule learner's accuracy curve (Chapter 6): 1-step prediction accuracy against env steps of experience.

A random policy explores the env; every ``validate_every`` training steps the model is scored -- without
learning -- on a fixed validation set of ``validation_steps`` transitions gathered by the same random policy
from other seeds. The thesis reports near-perfect prediction after about 2,000 steps in the Empty env.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from otta_lib.agents.worldcloner.imagination import model_feature_names, model_state
from otta_lib.agents.worldcloner.rules import RuleModel


def random_transitions(env, steps: int, seed: int) -> list[tuple]:
    """``steps`` world-model transitions ``(s, a, s')`` of a uniformly random policy, resetting as episodes end."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    state, out = model_state(env.symbolic_features()), []
    for _ in range(steps):
        action = int(rng.integers(env.action_space.n))
        _, reward, terminated, truncated, _ = env.step(action)
        out.append((state, action, model_state(env.symbolic_features(), terminated, reward > 0)))
        if terminated or truncated:
            env.reset(seed=int(rng.integers(2**31)))
        state = model_state(env.symbolic_features())
    return out


def accuracy_curve(env, train_steps: int = 5000, validate_every: int = 100, validation_steps: int = 1000,
                   seed: int = 0) -> pd.DataFrame:
    """Columns ``env_step, accuracy, unknown, rules``: the share of validation transitions predicted exactly, the
    share with no prediction at all, and the number of rules, after each ``validate_every`` training steps."""
    for name, value in (("train_steps", train_steps), ("validate_every", validate_every),
                        ("validation_steps", validation_steps)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    model = RuleModel.for_names(model_feature_names(env.get_wrapper_attr("symbolic_layout")))
    validation = random_transitions(env, validation_steps, seed=seed + 1)
    states = np.array([t[0] for t in validation])
    actions = np.array([t[1] for t in validation])
    targets = np.array([t[2] for t in validation])
    rows = []
    for i, (s, a, s_next) in enumerate(random_transitions(env, train_steps, seed=seed), start=1):
        model.update(s, a, s_next)
        if i % validate_every == 0:
            predicted, known = model.predict_batch(states, actions)
            correct = known & (predicted == targets).all(axis=1)
            rows.append({"env_step": i, "accuracy": float(correct.mean()), "unknown": float((~known).mean()),
                         "rules": model.num_rules})
    return pd.DataFrame(rows)


def steps_to_accuracy(curve: pd.DataFrame, level: float = 0.99) -> float:
    """The first ``env_step`` at which the curve reaches ``level`` (NaN if it never does)."""
    reached = curve[curve["accuracy"] >= level]
    return float(reached["env_step"].iloc[0]) if len(reached) else float("nan")
