"""PPO, as the thesis ran it: stable-baselines3's PPO with an MlpPolicy on the flattened image observation.

``PPOConfig()`` holds the thesis's hyper-parameters (appendix table "PPO Configuration"); anything the thesis
left unspecified is SB3's default, as in the original.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import gymnasium as gym
from minigrid.wrappers import ImgObsWrapper


@dataclass(frozen=True)
class PPOConfig:
    """stable-baselines3 PPO hyper-parameters; the defaults are the thesis's (appendix, PPO Configuration)."""

    learning_rate: float = 0.00075
    n_steps: int = 2048
    batch_size: int = 256
    n_epochs: int = 4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
                raise ValueError(f"PPOConfig.{f.name} must be a non-negative number, got {value!r}")
        for name in ("n_steps", "batch_size", "n_epochs"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"PPOConfig.{name} must be a positive int, got {getattr(self, name)!r}")

    @classmethod
    def from_dict(cls, values: dict) -> "PPOConfig":
        allowed = {f.name for f in fields(cls)}
        unknown = set(values) - allowed
        if unknown:
            raise ValueError(f"unknown PPO hyper-parameters {sorted(unknown)}; allowed: {sorted(allowed)}")
        return cls(**values)

    def minibatches_per_epoch(self, n_envs: int) -> int:
        """Gradient steps per epoch: SB3 splits the n_steps × n_envs rollout into batch_size minibatches."""
        return -(-self.n_steps * n_envs // self.batch_size)

    def as_dict(self) -> dict:
        return asdict(self)


def flat_image_wrappers() -> tuple:
    """The original's observation: MiniGrid's partial-view image, flattened for an MlpPolicy."""
    return (ImgObsWrapper, gym.wrappers.FlattenObservation)


def make_ppo(venv, config: PPOConfig, seed: int):
    """An SB3 PPO on ``venv`` with ``config``, seeded; the caller limits torch to one thread per run."""
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", venv, seed=seed, verbose=0, device="cpu", **config.as_dict())
