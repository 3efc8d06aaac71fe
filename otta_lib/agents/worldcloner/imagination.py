"""Imagination (Chapter 6, § Imagination-Based Policy Adaptation): the rule model as a gymnasium environment.

The world model's state is the env's symbolic feature vector with two *outcome* features appended,
``terminated`` and ``reached_goal`` (0 before a transition; what the env reported after it), so the same rules
that learn how objects move also learn which transitions end an episode and which reach the goal.

:class:`ImaginedEnv` plays an episode in the model:

- **start states** are real ones: the states the real env was in at its last resets (``add_start``), terrain
  included -- imagination never calls the real env;
- **dynamics**: ``model.predict(state, action)``; a transition the model has no rule for ends the imagined
  episode (truncated, ``info["unknown_transition"] = True``), since the model cannot say what happens;
- **termination**: the predicted ``terminated`` feature; **reward**: MiniGrid's sparse goal reward
  ``1 - 0.9 * t / max_steps`` when the predicted ``reached_goal`` feature is set, else 0 (the reward function is
  the task's, which the thesis keeps fixed across novelties; *whether* the goal is reached is the model's);
- **observation**: the predicted symbolic state rendered back into the real env's observation
  (:func:`otta_lib.novgrid.symbolic.apply_features`), in the real env's observation space.
"""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np

from otta_lib.novgrid.symbolic import SymbolicLayout, apply_features

OUTCOME_FEATURES = ("terminated", "reached_goal")


def model_state(features, terminated: bool = False, reached_goal: bool = False) -> np.ndarray:
    """A world-model state: symbolic features followed by the two outcome features."""
    return np.concatenate([np.asarray(features, dtype=np.int32), np.array([terminated, reached_goal], np.int32)])


def model_feature_names(layout: SymbolicLayout) -> tuple[str, ...]:
    return tuple(layout.names) + OUTCOME_FEATURES


class ImaginedEnv(gym.Env):
    """A MiniGrid task simulated by a world model; see the module docstring for what is modelled and how.

    ``template`` is the real env (a :class:`~otta_lib.novgrid.NoveltyInjection`), used only for its spaces, layout,
    mission and ``max_steps``; ``model`` needs ``predict(state, action) -> next_state | None``. ``starts`` is the
    list of start states, which several imagined envs can share.
    """

    metadata = {"render_modes": []}

    def __init__(self, template, model, starts: list | None = None, max_starts: int = 64):
        self.model = model
        self.layout: SymbolicLayout = template.get_wrapper_attr("symbolic_layout")
        self.observation_space = template.observation_space
        self.action_space = template.action_space
        self.max_steps = template.unwrapped.max_steps
        self.max_starts = max_starts
        self._starts: list = starts if starts is not None else []  # may be shared by several imagined envs
        self._sim = None
        self._state = None
        self._t = 0

    def add_start(self, real_env) -> None:
        """Remember the real env's current state (call right after a real reset) as a start state."""
        self._starts.append(copy.deepcopy(real_env.unwrapped))
        del self._starts[:-self.max_starts]

    @property
    def num_starts(self) -> int:
        return len(self._starts)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if not self._starts:
            raise RuntimeError("ImaginedEnv has no start states: call add_start(real_env) after a real reset")
        self._sim = copy.deepcopy(self._starts[int(self.np_random.integers(len(self._starts)))])
        self._state = model_state(self.layout.features(self._sim))
        self._t = 0
        return self._sim.gen_obs(), {"imagined": True}

    def step(self, action):
        self._t += 1
        predicted = self.model.predict(self._state, int(action))
        if predicted is None:
            return self._sim.gen_obs(), 0.0, False, True, {"imagined": True, "unknown_transition": True}
        predicted = np.asarray(predicted, dtype=np.int32)
        features, (terminated, reached_goal) = predicted[:-2], predicted[-2:]
        apply_features(self._sim, self.layout, features)
        self._sim.step_count = self._t
        reward = 1 - 0.9 * (self._t / self.max_steps) if reached_goal else 0.0
        # The outcome features describe this transition only: the next one starts from "not ended".
        self._state = model_state(features)
        truncated = self._t >= self.max_steps and not terminated
        return self._sim.gen_obs(), float(reward), bool(terminated), truncated, {"imagined": True,
                                                                                   "unknown_transition": False}
