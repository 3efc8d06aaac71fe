"""Registered ``NovGrid/`` gymnasium ids and the factories behind them.

``NovGrid/{Novelty}-{N}x{N}-v0`` is a novelty on its default base env (``NovGrid/DoorKeyChange-6x6-v0``);
``NovGrid/{Novelty}-{Env}-{N}x{N}-v0`` pairs it with another base env (``NovGrid/LavaProof-LavaMaze-9x9-v0``).
Every id needs an injection point: ``gym.make(id, injection_episode=k)`` or ``injection_step=n`` (or
``injection=`` an :class:`~otta_lib.schedule.InjectionPoint`). ``gym.make_vec(id, num_envs=N)`` builds a vector
env that counts the injection point over all N sub-environments (``vectorization_mode="async"`` for processes).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import gymnasium as gym

from otta_lib.novgrid import concepts as _concepts
from otta_lib.novgrid.catalogue import NOVELTIES, get_novelty
from otta_lib.novgrid.envs import BASE_ENVS, make_base_env
from otta_lib.novgrid.injection import NoveltyInjection
from otta_lib.schedule import InjectionPoint, resolve_injection
from otta_lib.vector import GymVecNoveltyInjection

if TYPE_CHECKING:  # stable-baselines3 (and torch with it) is imported only when an SB3 vector env is built
    from otta_lib.vector import SB3VecNoveltyInjection

NAMESPACE = "NovGrid"

_SIZES = {"DoorKey": (5, 6, 8), "TwoKeyDoorKey": (6, 8), "TwoKeyDoorKeyEither": (6, 8),
          "LavaShortcutMaze": (6, 8), "LavaMaze": (7, 9), "SimpleCrossing": (7, 9), "Empty": (5, 8)}
# Pairings used by later chapters beyond each novelty's default env.
_EXTRA_PAIRINGS = (("LavaProof", "LavaMaze"), ("LavaHurts", "LavaMaze"), ("LavaNotSafe", "LavaShortcutMaze"))

# Chapter 7's concept-labelled scene families (otta_lib.novgrid.concepts) join the novelty catalogue and the base
# envs here, so that a RunSpec, the registered ids and every per-id test see them like any other pairing.
NOVELTIES.update(_concepts.SCENE_NOVELTIES)
BASE_ENVS.update(_concepts.SCENE_ENVS)
_SIZES.update(_concepts.SCENE_SIZES)


@dataclass(frozen=True)
class NovGridSpec:
    """One registered pairing of a novelty with a base env of a given size."""

    novelty: str
    env: str
    size: int

    @property
    def id(self) -> str:
        default = NOVELTIES[self.novelty].default_env == self.env
        middle = "" if default else f"-{self.env}"
        return f"{NAMESPACE}/{self.novelty}{middle}-{self.size}x{self.size}-v0"


def injection_point(injection=None, injection_episode=None, injection_step=None) -> InjectionPoint:
    """Exactly one injection point, from exactly one of the three ways of giving it (NovGrid has no default)."""
    point = resolve_injection(injection, injection_episode, injection_step)
    if point is None:
        raise ValueError("give exactly one of injection=, injection_episode= or injection_step= "
                         "(NovGrid envs have no default injection point)")
    return point


def make_novgrid_env(novelty: str, env: str | None = None, size: int = 8, *, injection=None,
                     injection_episode=None, injection_step=None, **env_kwargs) -> NoveltyInjection:
    """A base grid world with one novelty injected at the given point.

    ``env`` defaults to the novelty's registered base env; ``env_kwargs`` go to the base env
    (``max_steps``, ``render_mode``, ...).
    """
    spec = get_novelty(novelty)
    base = make_base_env(env or spec.default_env, size, **env_kwargs)
    return NoveltyInjection(base, spec, injection_point(injection, injection_episode, injection_step))


def make_novgrid_vec_env(novelty: str, num_envs: int, env: str | None = None, size: int = 8, *,
                         vectorization_mode: str = "sync", injection=None, injection_episode=None,
                         injection_step=None, seed: int | None = None, **env_kwargs) -> GymVecNoveltyInjection:
    """A gymnasium vector env of ``num_envs`` copies whose injection point counts over all of them."""
    point = injection_point(injection, injection_episode, injection_step)
    modes = {"sync": gym.vector.SyncVectorEnv,
             # MiniGrid's MissionSpace has no shared-memory layout: observations travel through pipes.
             "async": lambda fns: gym.vector.AsyncVectorEnv(fns, shared_memory=False)}
    if vectorization_mode not in modes:
        raise ValueError(f"unknown vectorization_mode {vectorization_mode!r}; allowed: {sorted(modes)}")
    fns = [_EnvFactory(novelty, env, size, point, env_kwargs) for _ in range(_check_num_envs(num_envs))]
    return GymVecNoveltyInjection(modes[vectorization_mode](fns))


def make_novgrid_sb3_vec_env(novelty: str, num_envs: int, env: str | None = None, size: int = 8, *,
                             subprocess: bool = False, wrappers=(), injection=None, injection_episode=None,
                             injection_step=None, **env_kwargs) -> SB3VecNoveltyInjection:
    """A stable-baselines3 VecEnv (Dummy, or Subproc with ``subprocess=True``) with global injection counting.

    ``wrappers`` are applied, in order, outside the novelty wrapper of each sub-env (e.g. an observation
    wrapper that flattens the image for an ``MlpPolicy``).
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from otta_lib.vector import SB3VecNoveltyInjection

    point = injection_point(injection, injection_episode, injection_step)
    fns = [_EnvFactory(novelty, env, size, point, env_kwargs, tuple(wrappers))
           for _ in range(_check_num_envs(num_envs))]
    return SB3VecNoveltyInjection(SubprocVecEnv(fns) if subprocess else DummyVecEnv(fns))


def _check_num_envs(num_envs) -> int:
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
    return num_envs


@dataclass(frozen=True)
class _EnvFactory:
    """A picklable constructor for one sub-environment (subprocess vector envs send it to the workers)."""

    novelty: str
    env: str | None
    size: int
    point: InjectionPoint
    env_kwargs: dict
    wrappers: tuple = ()

    def __call__(self):
        made = make_novgrid_env(self.novelty, self.env, self.size, injection=self.point, **self.env_kwargs)
        for wrapper in self.wrappers:
            made = wrapper(made)
        return made


def novgrid_specs() -> list[NovGridSpec]:
    pairs = [(name, n.default_env) for name, n in NOVELTIES.items()] + list(_EXTRA_PAIRINGS)
    return [NovGridSpec(novelty, env, size) for novelty, env in pairs for size in _SIZES[env]]


def registered_ids() -> list[str]:
    return [s.id for s in novgrid_specs()]


def register_novgrid_envs() -> None:
    for spec in novgrid_specs():
        if spec.id in gym.registry:
            continue
        gym.register(
            id=spec.id,
            entry_point=make_novgrid_env,
            vector_entry_point=make_novgrid_vec_env,
            kwargs={"novelty": spec.novelty, "env": spec.env, "size": spec.size},
        )


assert set(_SIZES) == set(BASE_ENVS), "every base env needs registered sizes"
