"""Novelty injection that counts globally over vector environments (gymnasium and stable-baselines3).

The original NovGrid counted episodes per worker, so with N workers the novelty arrived N times late and a
worker could hand back the old task's observation at the switch. Here one :class:`~otta_lib.schedule.PhaseClock`
lives at the vector level and tells each sub-environment which phase its next episode belongs to.

A sub-environment takes part through the *phased-env protocol*, which :class:`otta_lib.novgrid.NoveltyInjection`
and the :mod:`otta_lib.control` environments implement:

- ``injection_points``: the schedule (a tuple of :class:`~otta_lib.schedule.InjectionPoint`);
- ``drive_phase_externally()``: stop counting on its own; each reset then starts phase ``next_phase``;
- ``next_phase``: a settable ``int`` (gymnasium's ``set_attr`` reaches it through wrappers);
- ``set_next_phase(phase)``: the same as a method (SB3's ``set_attr`` only sets the outermost wrapper, so the
  SB3 path calls this through ``env_method``).

Semantics (the same for one env and for N): ``step=n`` switches every sub-environment at its first reset once
the N environments together have taken ``n`` transitions, counted at vector-step boundaries; ``episode=k``
switches the episode whose global index is ``k`` and every later one, episodes being numbered in the order they
start, ties inside a vector step broken by sub-environment index.

:class:`GymVecNoveltyInjection` needs gymnasium only. :class:`SB3VecNoveltyInjection` subclasses
stable-baselines3's ``VecEnvWrapper`` and is defined on first access (``from otta_lib.vector import
SB3VecNoveltyInjection``), which is when stable-baselines3 -- and torch -- get imported.
"""

from __future__ import annotations

import inspect

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorWrapper

from otta_lib.schedule import PhaseClock, as_injection_point


def _common_schedule(schedules) -> tuple:
    schedules = [tuple(as_injection_point(p) for p in s) for s in schedules]
    if any(s != schedules[0] for s in schedules):
        raise ValueError(f"sub-environments disagree on their injection schedule: {schedules}")
    return schedules[0]


class _VectorPhaseBook:
    """The vector-level clock plus what phase each sub-environment is set to start next."""

    def __init__(self, schedule, num_envs: int):
        self.clock = PhaseClock(schedule)
        self.num_envs = num_envs

    def start_all(self) -> list[int]:
        return [self.clock.start_episode() for _ in range(self.num_envs)]

    def start_some(self, indices) -> list[int]:
        return [self.clock.start_episode() for _ in indices]


def _set_obs(batch, index: int, obs) -> None:
    if isinstance(batch, dict):
        for key in batch:
            batch[key][index] = obs[key]
    elif isinstance(batch, tuple):
        for part, value in zip(batch, obs):
            part[index] = value
    else:
        batch[index] = obs




class GymVecNoveltyInjection(VectorWrapper):
    """Global novelty injection for a gymnasium ``VectorEnv`` (Sync or Async) of phased envs.

    Needs ``autoreset_mode=NEXT_STEP`` (gymnasium's default): a sub-environment that finished in one step is
    reset in the next, so the phase its next episode belongs to is known, and set, before that reset.
    """

    def __init__(self, env: gym.vector.VectorEnv):
        super().__init__(env)
        mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if mode != AutoresetMode.NEXT_STEP:
            raise ValueError(f"GymVecNoveltyInjection supports autoreset_mode NEXT_STEP only, got {mode!r}")
        schedule = _common_schedule(env.get_attr("injection_points"))
        env.call("drive_phase_externally")
        self._book = _VectorPhaseBook(schedule, env.num_envs)
        self._current = np.zeros(env.num_envs, dtype=int)
        self._resetting = np.zeros(env.num_envs, dtype=bool)

    # gymnasium's VectorWrapper does not forward these; the sub-environments' attributes stay reachable.
    def get_attr(self, name: str):
        return self.env.get_attr(name)

    def set_attr(self, name: str, values):
        return self.env.set_attr(name, values)

    def call(self, name: str, *args, **kwargs):
        return self.env.call(name, *args, **kwargs)

    def _set_next(self, wanted: np.ndarray) -> None:
        if not np.array_equal(wanted, self._current):
            self.env.set_attr("next_phase", [int(p) for p in wanted])
            self._current = wanted

    def reset(self, *, seed=None, options=None):
        """As the vector env's reset; an int ``seed`` seeds sub-env ``i`` with :func:`otta_lib.seeding.env_seed`
        ``(seed, TRAIN, i)`` rather than gymnasium's ``seed + i`` (a list of seeds is passed through as given)."""
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            from otta_lib.seeding import TRAIN, env_seeds

            seed = env_seeds(int(seed), TRAIN, self.num_envs)
        self._set_next(np.array(self._book.start_all()))
        self._resetting[:] = False
        return self.env.reset(seed=seed, options=options)

    def step(self, actions):
        resetting = np.flatnonzero(self._resetting)
        if len(resetting):
            wanted = self._current.copy()
            wanted[resetting] = self._book.start_some(resetting)
            self._set_next(wanted)
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        self._book.clock.record_steps(self.num_envs - len(resetting))
        self._resetting = np.logical_or(terminations, truncations)
        return obs, rewards, terminations, truncations, infos


def __getattr__(name: str):
    # SB3VecNoveltyInjection subclasses stable-baselines3's VecEnvWrapper, and importing stable-baselines3 imports
    # torch (seconds and hundreds of MB). The class is defined on first use -- when an SB3 vector env is built --
    # so that importing otta_lib for the environments alone never loads torch.
    if name == "SB3VecNoveltyInjection":
        cls = _define_sb3_wrapper()
        globals()[name] = cls  # later lookups, isinstance checks and pickling all see this one class
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | {"SB3VecNoveltyInjection"})


def _define_sb3_wrapper() -> type:
    """Define :class:`SB3VecNoveltyInjection` (imports stable-baselines3; called once, by ``__getattr__``)."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class SB3VecNoveltyInjection(VecEnvWrapper):
        """Global novelty injection for a stable-baselines3 ``VecEnv`` (Dummy or Subproc) of phased envs.

        SB3 resets a finished sub-environment inside ``step`` before this wrapper sees the ``done``. When that reset
        started the wrong phase -- only at a switch -- the sub-environment is reset again into the right phase and
        its observation replaced, so the batch never carries the old task's first observation.
        """

        def __init__(self, venv):
            super().__init__(venv)
            schedule = _common_schedule(venv.get_attr("injection_points"))
            venv.env_method("drive_phase_externally")
            self._book = _VectorPhaseBook(schedule, venv.num_envs)
            self._current = [0] * venv.num_envs  # phase each sub-env would start next, as set there

        @property
        def phase(self) -> int:
            """The phase of the most recently started episode (0 until the first injection point is reached)."""
            return self._book.clock.phase

        # VecEnv.__init__ gives every wrapper a list of empty reset infos of its own, which would hide the wrapped
        # env's (SB3 keeps each sub-env's latest reset info there, beside the auto-reset observation): a Dreamer
        # storing ``info["concepts"]`` would find no concepts at any reset. Read them through; ignore the assignment.
        @property
        def reset_infos(self) -> list[dict]:
            return self.venv.reset_infos

        @reset_infos.setter
        def reset_infos(self, _value) -> None:
            pass

        def __getstate__(self):
            # SB3's VecEnvWrapper keeps ``inspect.getmembers`` of its class, which cannot be pickled; a resumable
            # agent's checkpoint pickles its training env mid-episode, so leave it out and rebuild it on load.
            return {k: v for k, v in self.__dict__.items() if k != "class_attributes"}

        def __setstate__(self, state):
            self.__dict__.update(state)
            self.class_attributes = dict(inspect.getmembers(self.__class__))

        def _set_next(self, index: int, phase: int) -> None:
            if self._current[index] != phase:
                self.venv.env_method("set_next_phase", phase, indices=[index])
                self._current[index] = phase

        def seed(self, seed: int | None = None):
            """Seed sub-env ``i`` with :func:`otta_lib.seeding.env_seed` ``(seed, TRAIN, i)`` at the next reset,
            not SB3's ``seed + i`` (which makes runs ``s`` and ``s + 1`` share streams); returns the seeds."""
            if seed is None:
                return self.venv.seed(None)
            from otta_lib.seeding import TRAIN, env_seeds

            self.venv.seed(seed)  # SB3's own bookkeeping; the per-env seeds are replaced right after
            self.venv._seeds = env_seeds(seed, TRAIN, self.num_envs)
            return list(self.venv._seeds)

        def reset(self):
            phases = self._book.start_all()
            for i, phase in enumerate(phases):
                self._set_next(i, phase)
            return self.venv.reset()

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            self._book.clock.record_steps(self.num_envs)
            done_idx = np.flatnonzero(dones)
            if len(done_idx):
                for i, phase in zip(done_idx, self._book.start_some(done_idx)):
                    if phase != self._current[i]:
                        # The reset inside step started the old phase: start the episode again in the new one.
                        self._set_next(i, phase)
                        new_obs, new_info = self.venv.env_method("reset", indices=[int(i)])[0]
                        _set_obs(obs, int(i), new_obs)
                        reset_infos = list(self.venv.reset_infos)   # SubprocVecEnv keeps a tuple
                        reset_infos[int(i)] = new_info
                        self.venv.reset_infos = reset_infos
            return obs, rewards, dones, infos

    SB3VecNoveltyInjection.__module__ = __name__
    SB3VecNoveltyInjection.__qualname__ = "SB3VecNoveltyInjection"
    return SB3VecNoveltyInjection
