"""A uniform-random agent for otta's OTTA suite, written against the agent protocol alone (no otta import).

    otta evaluate examples/random_agent.py:make --suite smoke

It never learns: its report card is the floor every learning agent should clear.
"""

import numpy as np


class RandomAgent:
    def __init__(self, task):
        self.venv, self.seed = task.venv, task.seed
        self.action_space = task.action_space
        self.action_space.seed(task.seed)  # every draw follows the run's seed

    def learn(self, total_steps, recorder):
        self.venv.seed(self.seed)  # the sub-envs' layouts follow the run's seed too
        self.venv.reset()
        steps = 0
        while steps < total_steps:
            actions = np.array([self.action_space.sample() for _ in range(self.venv.num_envs)])
            _, rewards, dones, infos = self.venv.step(actions)
            steps += self.venv.num_envs
            # after every vector-env step: what happened, and the env's current phase
            recorder.step(steps, rewards, dones, infos, self.venv.phase)

    def act(self, observation, state, deterministic):
        return self.action_space.sample(), None  # uniform in both evaluation modes; no memory

    def updates(self):
        return {"policy_updates": 0}  # no gradient step, ever


def make(task):
    """The factory otta calls once per run with the run's AgentTask (env, seed, budget, spaces)."""
    return RandomAgent(task)
