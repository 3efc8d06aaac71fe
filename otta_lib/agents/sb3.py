"""A stable-baselines3 model behind the :class:`~otta_lib.agents.base.Agent` protocol: :class:`SB3Agent`."""

from __future__ import annotations

import contextlib

from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import Logger


class _Recording(BaseCallback):
    """Hands every vector-env step of SB3's rollouts to the run's recorder."""

    def __init__(self, recorder):
        super().__init__()
        self.recorder = recorder

    def _on_step(self) -> bool:
        self.recorder.step(self.num_timesteps, self.locals["rewards"], self.locals["dones"], self.locals["infos"],
                           self.training_env.phase)
        return True


class SB3Agent:
    """An SB3 on-policy ``model`` learning on ``venv``; ``callbacks`` run before the recorder on every step.

    ``policy_updates`` counts gradient steps: SB3 counts epochs in ``_n_updates`` and each epoch is
    ``minibatches_per_epoch`` minibatches; a model whose minibatch count varies (WorldCloner's mixed buffers)
    counts them itself in ``gradient_steps``.

    The model logs nowhere: left to itself, every ``learn`` call makes an empty ``SB3-<date>`` folder in the
    system's temp directory (SB3's default logger), a thousand of them per sweep.
    """

    def __init__(self, model, venv, minibatches_per_epoch: int, callbacks=()):
        model.set_logger(Logger(folder=None, output_formats=[]))
        self.model, self.venv = model, venv
        self.minibatches_per_epoch = minibatches_per_epoch
        self.callbacks = list(callbacks)

    def learn(self, total_steps: int, recorder) -> None:
        self.model.learn(total_timesteps=total_steps, callback=CallbackList([*self.callbacks, _Recording(recorder)]))

    def act(self, observation, state, deterministic: bool):
        return self.model.predict(observation, state, deterministic=deterministic)

    def acting(self, mode: str):
        """Deterministic evaluation of a noisy policy (NoisyNets) uses its mean weights; all else acts as is."""
        mean_weights = getattr(self.model.policy, "mean_weights", None)
        return mean_weights() if mode == "deterministic" and mean_weights is not None else contextlib.nullcontext()

    def updates(self) -> dict[str, int]:
        counted = getattr(self.model, "gradient_steps", None)
        steps = counted if counted is not None else self.model._n_updates * self.minibatches_per_epoch
        return {"policy_updates": int(steps)}

    def close(self) -> None:
        self.venv.close()
