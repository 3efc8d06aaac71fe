"""Advantage actor-critic (stable-baselines3's A2C, which the thesis does not use) for otta's OTTA suite.

    otta evaluate examples/a2c_agent.py:make --suite small

otta's SB3Agent adapts any SB3 on-policy model to the agent protocol: it hands every vector-env step of SB3's
rollouts to the recorder and acts with model.predict.
"""

from stable_baselines3 import A2C

from otta_lib.agents.sb3 import SB3Agent

# SB3's A2C defaults (RMSprop, lr 7e-4, gamma 0.99), with rollouts of 16 steps per env instead of 5, which cuts
# the per-update overhead on one CPU core, and the thesis's PPO entropy bonus (0.01), the same on every task.
HYPER_PARAMETERS = {"n_steps": 16, "ent_coef": 0.01}


def make(task):
    model = A2C("MlpPolicy", task.venv, seed=task.seed, device="cpu", verbose=0, **HYPER_PARAMETERS)
    # One gradient step per rollout: A2C's update counter is its policy's gradient steps.
    return SB3Agent(model, task.venv, minibatches_per_epoch=1)
