"""The contract every intrinsic-reward module follows, and the small pieces they share.

A module sees one PPO rollout at a time as a :class:`Rollout` of plain arrays shaped ``(T, N, ...)`` (T steps of
N envs). :meth:`IntrinsicReward.compute` returns the *unscaled* intrinsic reward of every transition, shape
``(T, N)``, finite, float32; the agent multiplies it by β and adds it to the task reward **before** PPO computes
returns and advantages (the original study added it afterwards, so PPO never trained on it).
:meth:`IntrinsicReward.update` then trains the module's own networks on the same rollout.

Determinism and isolation: a module draws all its randomness from its own seeded generators
(``self.rng`` for numpy, ``self.generator`` for torch) and builds its networks under :func:`isolated_torch_seed`,
so creating or training it never moves the global RNG that PPO samples from. That is what makes an agent with
β = 0 bit-identical to plain PPO.

Episodes: ``dones[t, i]`` is true when env ``i``'s episode ended with transition ``t``, so ``observations[t + 1,
i]`` is the first observation of a new episode. ``next_observations`` holds the true successor, the terminal
observation at an episode end. Modules with an episodic memory (NGU, RIDE, RISE, REVD) clear it at episode ends
and carry an unfinished episode's memory over to the next rollout.

Strength. Every method's config carries the agent-side settings of :class:`IntrinsicConfig`: ``beta`` (β, the
scale of ``β · r_int``), ``beta_preset`` (where β comes from when ``beta`` is not given) and ``normalise`` (how
the agent rescales r_int before multiplying by β; see :mod:`otta_lib.agents.exploration.agent`):

- ``beta_preset="calibrated"`` (default): one β shared by every method, :data:`CALIBRATED_BETA`, for rewards the
  agent normalises by their running standard deviation (``normalise="running"``). Normalised rewards share one
  scale, so one β gives every method the same strength relative to the task reward; the value is picked by the
  calibration sweep (:mod:`otta_lib.experiments.calibration`).
- ``beta_preset="thesis"``: the method's own β from the thesis's appendix hyper-parameter table
  (``THESIS_BETA`` of its config class), on *unnormalised* rewards (``normalise="none"``), as the thesis ran
  them. Those values were tuned on code where the intrinsic reward never reached PPO's update, so they carry no
  information about a good strength; they are kept to reproduce the original configuration.

An explicit ``beta=`` (or ``normalise=``) overrides what the preset would give. The fields keep what was asked
(``None``: "from the preset"); :attr:`IntrinsicConfig.resolved_beta` and
:attr:`IntrinsicConfig.resolved_normalise` are what the agent uses.
"""

from __future__ import annotations

import contextlib
from abc import ABC, abstractmethod
from dataclasses import dataclass, fields
from typing import ClassVar

import gymnasium as gym
import numpy as np
import torch
from torch import nn


@dataclass(frozen=True)
class Rollout:
    """One rollout of N envs, time-major."""

    observations: np.ndarray        # (T, N, obs_dim) float32: s_t
    actions: np.ndarray             # (T, N) int64 for Discrete, (T, N, act_dim) float32 for Box
    next_observations: np.ndarray   # (T, N, obs_dim) float32: s_{t+1} (the terminal observation at an end)
    dones: np.ndarray               # (T, N) bool: the episode ended with this transition

    def __post_init__(self):
        t, n = self.dones.shape
        for name in ("observations", "actions", "next_observations"):
            shape = getattr(self, name).shape
            if shape[:2] != (t, n):
                raise ValueError(f"Rollout.{name} has shape {shape}; expected it to start with (T, N) = {(t, n)}")

    @property
    def n_steps(self) -> int:
        return self.dones.shape[0]

    @property
    def n_envs(self) -> int:
        return self.dones.shape[1]

    def flat(self, name: str) -> np.ndarray:
        """Field ``name`` with the (T, N) axes merged into one, step-major."""
        array = getattr(self, name)
        return array.reshape(self.n_steps * self.n_envs, *array.shape[2:])


def episode_segments(dones: np.ndarray):
    """``(start, stop)`` slices of one env's time axis, one per (possibly unfinished) episode piece."""
    ends = np.flatnonzero(dones) + 1
    starts = np.concatenate([[0], ends])
    stops = np.concatenate([ends, [len(dones)]])
    return [(int(a), int(b)) for a, b in zip(starts, stops) if b > a]


#: The β of ``beta_preset="calibrated"``, shared by every intrinsic method, for running-std-normalised rewards:
#: the small calibration sweep's pick (``calibration.pick_beta`` over the 36 method runs and 3 PPO runs in
#: ``data/runs/exploration-calibration/small``: IQM source AUC 0.108 at β = 1e-4, 0.137 at 1e-3, 0.004 at 1e-2;
#: PPO alone 0.120). β · Σ r̃_int over an untrained policy's 360-step DoorKey-6x6 episode is then 0.1 to 0.7,
#: below the task return of at most 1. tests/test_exploration_calibration.py checks that this value is still
#: what the rule picks from those runs.
CALIBRATED_BETA = 1e-3
BETA_PRESETS = ("calibrated", "thesis")
NORMALISATIONS = ("running", "none")
_DEFAULT_NORMALISATION = {"calibrated": "running", "thesis": "none"}
_STRENGTH_FIELDS = ("beta", "beta_preset", "normalise")


@dataclass(frozen=True)
class IntrinsicConfig:
    """Fields every method's config has; each method subclasses it with its own and sets ``THESIS_BETA``.

    ``beta``: β, or ``None`` for the preset's; ``beta_preset``: one of :data:`BETA_PRESETS`; ``normalise``: one of
    :data:`NORMALISATIONS`, or ``None`` for the preset's (``"running"`` for ``"calibrated"``, ``"none"`` for
    ``"thesis"``). Every other field must be a finite number >= 0 (ints where annotated ``int``), except fields
    annotated ``str``, whose subclass checks them.
    """

    beta: float | None = None
    beta_preset: str = "calibrated"
    normalise: str | None = None

    THESIS_BETA: ClassVar[float] = 0.0  # the appendix's tuned β of the method (set by each subclass)

    def __post_init__(self):
        name = type(self).__name__
        if self.beta is not None and (isinstance(self.beta, bool) or not isinstance(self.beta, (int, float))
                                      or not np.isfinite(self.beta) or self.beta < 0):
            raise ValueError(f"{name}.beta must be a finite number >= 0 (or None for the preset's), got {self.beta!r}")
        if self.beta_preset not in BETA_PRESETS:
            raise ValueError(f"unknown {name}.beta_preset {self.beta_preset!r}; allowed: {list(BETA_PRESETS)}")
        if self.normalise is not None and self.normalise not in NORMALISATIONS:
            raise ValueError(f"unknown {name}.normalise {self.normalise!r}; allowed: {list(NORMALISATIONS)} "
                             f"(or None for the preset's)")
        for f in fields(self):
            if f.name in _STRENGTH_FIELDS or f.type in ("str", str):
                continue  # choices: validated above, or by the subclass that declares them
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value < 0:
                raise ValueError(f"{name}.{f.name} must be a finite number >= 0, got {value!r}")
            if f.type in ("int", int) and not isinstance(value, int):
                raise ValueError(f"{name}.{f.name} must be an int, got {value!r}")

    @property
    def resolved_beta(self) -> float:
        """The β the agent uses: ``beta`` if given, else the preset's."""
        if self.beta is not None:
            return float(self.beta)
        return CALIBRATED_BETA if self.beta_preset == "calibrated" else float(self.THESIS_BETA)

    @property
    def resolved_normalise(self) -> str:
        """The normalisation the agent applies: ``normalise`` if given, else the preset's."""
        return self.normalise if self.normalise is not None else _DEFAULT_NORMALISATION[self.beta_preset]


@contextlib.contextmanager
def isolated_torch_seed(seed: int):
    """Run the block with torch's global CPU RNG seeded to ``seed`` and restore the caller's RNG state after."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


class IntrinsicReward(ABC):
    """Base class of an intrinsic-reward module; see the module docstring for the contract."""

    def __init__(self, observation_space: gym.spaces.Box, action_space: gym.spaces.Space, config, seed: int):
        if not isinstance(observation_space, gym.spaces.Box) or len(observation_space.shape) != 1:
            raise ValueError(f"{type(self).__name__} needs a flat Box observation space, got {observation_space}")
        if not isinstance(action_space, (gym.spaces.Discrete, gym.spaces.Box)):
            raise ValueError(f"{type(self).__name__} needs a Discrete or Box action space, got {action_space}")
        self.observation_space, self.action_space, self.config = observation_space, action_space, config
        self.obs_dim = int(observation_space.shape[0])
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        self.action_dim = int(action_space.n) if self.discrete else int(np.prod(action_space.shape))
        self.rng = np.random.default_rng(seed)
        self.generator = torch.Generator().manual_seed(seed)
        self.seed = seed

    @abstractmethod
    def compute(self, rollout: Rollout) -> np.ndarray:
        """The unscaled intrinsic reward of every transition, shape ``(T, N)``, float32, finite."""

    def update(self, rollout: Rollout) -> None:
        """Train the module's networks on ``rollout`` (after :meth:`compute`); modules without any do nothing."""

    # -- shared helpers -------------------------------------------------------------------------------------

    def minibatches(self, n: int, batch_size: int):
        """Index arrays covering ``range(n)`` once in a random order (this module's RNG), ``batch_size`` each."""
        order = self.rng.permutation(n)
        return [order[i:i + batch_size] for i in range(0, n, batch_size)]

    def fit_one_pass(self, loss, *arrays) -> None:
        """One pass of ``self.optimizer`` over ``arrays`` (same length) in random minibatches of
        ``config.batch_size``: each step minimises ``loss(*(a[batch] for a in arrays))``."""
        for batch in self.minibatches(len(arrays[0]), self.config.batch_size):
            value = loss(*(a[batch] for a in arrays))
            self.optimizer.zero_grad()
            value.backward()
            self.optimizer.step()

    def inverse_dynamics_loss(self, predicted_actions: torch.Tensor, actions: np.ndarray) -> torch.Tensor:
        """How well ``predicted_actions`` (inverse-model outputs) recover ``actions``: softmax cross-entropy on
        logits for Discrete actions, mean squared error for Box (ICM's, RIDE's and NGU's inverse model)."""
        if self.discrete:
            return nn.functional.cross_entropy(predicted_actions, torch.as_tensor(actions).long().reshape(-1))
        return nn.functional.mse_loss(predicted_actions, self.action_features(actions))

    def action_features(self, actions: np.ndarray) -> torch.Tensor:
        """Actions as network input: one-hot for Discrete, float vectors for Box; shape (B, action_dim)."""
        actions = torch.as_tensor(actions)
        if self.discrete:
            return nn.functional.one_hot(actions.long().reshape(-1), self.action_dim).float()
        return actions.float().reshape(-1, self.action_dim)


def mlp(in_dim: int, out_dim: int, hidden: int = 256, layers: int = 2) -> nn.Sequential:
    """A ReLU MLP with ``layers`` hidden layers of width ``hidden`` (the embedding and model networks here)."""
    modules, width = [], in_dim
    for _ in range(layers):
        modules += [nn.Linear(width, hidden), nn.ReLU()]
        width = hidden
    modules.append(nn.Linear(width, out_dim))
    return nn.Sequential(*modules)


def knn_distances(queries: torch.Tensor, keys: torch.Tensor, k: int, exclude_self: bool = False) -> torch.Tensor:
    """Euclidean distance from each query to its ``k``-th nearest key (k >= 1), shape (Q,).

    With ``exclude_self`` the queries are the keys and each point's zero distance to itself is skipped. When
    there are fewer than k candidates, the farthest one is used. Distances are computed in float64 (identical
    points come out within ~1e-7 of each other) and returned in the queries' dtype.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    # cdist's matrix-multiply expansion (used above 25 rows) puts identical float32 points ~1e-3 apart; in
    # float64 the same fast path is within ~1e-7, and it is 3x faster than the direct computation
    distances = torch.cdist(queries.double(), keys.double()).to(queries.dtype)
    offset = 1 if exclude_self else 0
    available = keys.shape[0] - offset
    if available < 1:
        return torch.zeros(queries.shape[0])
    kth = min(k, available) + offset
    return torch.topk(distances, kth, dim=1, largest=False).values[:, -1]


def as_tensor(array: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.asarray(array, dtype=np.float32))
