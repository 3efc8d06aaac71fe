"""``NovControlEnv``: a gymnasium ``Env`` over a dm_control suite task whose physics a novelty changes.

Contract:

- Observations are the task's dm_control observation dict, flattened in the suite's key order into a
  ``Box(float32)``; actions are a ``Box(float32)`` with the action spec's bounds.
- ``reset(seed=s)`` reseeds the task's ``RandomState`` with ``s`` (any non-negative int; the runner's seeds are
  64-bit): the same seed and actions give the same trajectory. Episodes end at the suite's time limit
  (``truncated``) or on a task termination with discount 0 (``terminated``).
- Phases follow the schedule in ``injection`` (see :mod:`otta_lib.schedule`). The env implements the
  phased-env protocol of :mod:`otta_lib.vector`: ``injection_points``, ``drive_phase_externally()``,
  ``next_phase`` (and ``set_next_phase``, which the stable-baselines3 wrapper calls). The phase is decided at
  ``reset`` only; at the first reset of a new phase the physics is rebuilt from the edited MJCF. Physics are
  cached per value, so a phase that repeats an earlier value reuses its model.
- ``info`` from ``reset`` and ``step`` holds ``phase`` (``"pre"``, ``"post"``, ``"post1"``, ...),
  ``novelty_phase`` (int) and ``novelty_value`` (the edited quantity in this episode).
"""

from __future__ import annotations

import os
from typing import Sequence

import gymnasium as gym
import numpy as np
from dm_control.rl import control
from dm_control.suite import common
from gymnasium import spaces

from otta_lib.control.domains import Domain, get_domain
from otta_lib.control.novelties import PhysicsNovelty, get_novelty
from otta_lib.schedule import InjectionPoint, PhaseClock, as_injection_point, phase_name, resolve_injection

# One million environment steps: 1000 episodes of every task here (all three run 1000 steps per episode).
DEFAULT_INJECTION = InjectionPoint(step=1_000_000)


def as_schedule(injection) -> tuple[InjectionPoint, ...]:
    """An injection point (``InjectionPoint`` or ``{"episode": k}``/``{"step": n}``) or a sequence of them."""
    if isinstance(injection, (InjectionPoint, dict)):
        return (as_injection_point(injection),)
    if isinstance(injection, Sequence) and not isinstance(injection, (str, bytes)):
        return tuple(as_injection_point(p) for p in injection)
    raise ValueError(
        f"injection must be an InjectionPoint, a dict with 'episode' or 'step', or a sequence of them; got {injection!r}"
    )


def mt19937_seed(seed: int):
    """``seed`` in a form ``RandomState.seed`` takes: itself below 2**32, else its 32-bit words (low first).

    The run seeds of :mod:`otta_lib.seeding` are 64-bit, and the legacy ``RandomState`` the dm_control tasks draw
    their initial states from only takes ints below 2**32 (or an array of 32-bit words). Splitting into words
    keeps every bit, so distinct seeds stay distinct streams; small seeds keep their old trajectories.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    seed = int(seed)
    if seed < 2**32:
        return seed
    words = []
    while seed:
        words.append(seed & 0xFFFFFFFF)
        seed >>= 32
    return np.array(words, dtype=np.uint32)


class PhasePhysics:
    """Builds, and caches per value, the dm_control ``Environment`` of each value the novelty takes.

    The suite's own constructors are mirrored: ``Physics.from_xml_string(edited_xml, assets)``, the suite
    task, ``control.Environment(physics, task, time_limit, control_timestep)``. All tasks share one
    ``RandomState``, so reseeding it reseeds every phase.
    """

    def __init__(self, novelty: PhysicsNovelty, domain: Domain, task: str, time_limit: float, random):
        self.novelty = novelty
        self.domain = domain
        self.task_name = task
        self.suite_task = domain.task(task)
        self.time_limit = time_limit
        self.random = random
        self._envs: dict[float, control.Environment] = {}

    def env(self, value: float) -> control.Environment:
        if value not in self._envs:
            xml = self.novelty.edited_xml(self.suite_task.xml(), value)
            physics = self.domain.physics_cls.from_xml_string(xml, common.ASSETS)
            task = self.suite_task.make_task(physics, self.random)
            kwargs = {} if self.domain.control_timestep is None else {"control_timestep": self.domain.control_timestep}
            self._envs[value] = control.Environment(physics, task, time_limit=self.time_limit, **kwargs)
        return self._envs[value]

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()

    # Pickling (and deep copies): the suite task is named, not pickled (it holds the suite's constructors); the
    # built Environments travel whole, physics state, step count and the shared RandomState included.
    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != "suite_task"}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.suite_task = self.domain.task(self.task_name)


class NovControlEnv(gym.Env):
    """A dm_control suite task whose physics changes at the injection points; see the module docstring.

    Args:
        novelty: a catalogue name (``"WalkerThighIncrease"``, ...) or a :class:`PhysicsNovelty`.
        injection: one injection point, or a sequence of them (one per novelty in ``values``); or give
            ``injection_episode=k`` / ``injection_step=n`` as with NovGrid. Default: ``DEFAULT_INJECTION``.
        values: optional per-phase values overriding the novelty's, e.g. ``(0.225, 0.3, 0.175)`` with two points.
        task: the suite task (default: the novelty's, e.g. ``"walk"``).
        time_limit: episode length in seconds (default: the suite's for the domain).
        render_mode: ``None`` or ``"rgb_array"``; ``render_size`` is (height, width), ``camera_id`` a suite camera.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        novelty="WalkerThighIncrease",
        injection=None,
        values: Sequence[float] | None = None,
        task: str | None = None,
        time_limit: float | None = None,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (240, 320),
        camera_id: int = 0,
        injection_episode: int | None = None,
        injection_step: int | None = None,
    ):
        novelty = get_novelty(novelty)
        # The same injection keywords as NovGrid's envs; without any, DEFAULT_INJECTION.
        injection = resolve_injection(injection, injection_episode, injection_step)
        injection = DEFAULT_INJECTION if injection is None else injection
        if values is not None:
            novelty = novelty.with_values(*values)
        self.injection_points = as_schedule(injection)
        if len(self.injection_points) != novelty.num_novelties:
            raise ValueError(
                f"novelty {novelty.name!r} has {len(novelty.values)} phase values {novelty.values}, which needs "
                f"{novelty.num_novelties} injection point(s); got {len(self.injection_points)}: {self.injection_points}"
            )
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"unknown render_mode {render_mode!r}; allowed: None, {self.metadata['render_modes']}")
        domain = get_domain(novelty.domain)
        if time_limit is None:
            time_limit = domain.time_limit
        if isinstance(time_limit, bool) or not isinstance(time_limit, (int, float)) or not time_limit > 0:
            raise ValueError(f"time_limit must be a positive number of seconds, got {time_limit!r}")

        self.novelty = novelty
        self.task_name = task if task is not None else novelty.default_task
        self.render_mode = render_mode
        self.render_size = tuple(render_size)
        self.camera_id = camera_id
        self._random = np.random.RandomState()
        self._phases = PhasePhysics(novelty, domain, self.task_name, float(time_limit), self._random)
        self._clock = PhaseClock(self.injection_points)
        self._external = False
        self._next_phase = 0
        self._phase = 0
        self._dm_env = self._phases.env(novelty.values[0])
        self._needs_reset = True

        # The suite's observation dicts are ordered; that order, fixed here, is the flattening order in every phase
        # (a novelty changes sizes and masses, never which observations exist).
        obs_spec = self._dm_env.observation_spec()
        self._obs_keys = tuple(obs_spec)
        size = sum(int(np.prod(spec.shape)) for spec in obs_spec.values())
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)
        spec = self._dm_env.action_spec()
        self.action_space = spaces.Box(
            spec.minimum.astype(np.float32), spec.maximum.astype(np.float32), shape=spec.shape, dtype=np.float32
        )

    # --- phased-env protocol -------------------------------------------------------------------------------
    def drive_phase_externally(self) -> None:
        """Stop counting episodes and steps here; each reset then starts phase ``next_phase``."""
        self._external = True

    @property
    def next_phase(self) -> int:
        return self._next_phase

    @next_phase.setter
    def next_phase(self, phase: int) -> None:
        num_phases = len(self.novelty.values)
        if isinstance(phase, bool) or not isinstance(phase, (int, np.integer)) or not 0 <= phase < num_phases:
            raise ValueError(f"next_phase must be an int in 0..{num_phases - 1}, got {phase!r}")
        self._next_phase = int(phase)

    def set_next_phase(self, phase: int) -> None:
        self.next_phase = phase

    # --- what the current episode is -----------------------------------------------------------------------
    @property
    def phase(self) -> int:
        """Phase of the current (or, before the first reset, the upcoming source) episode."""
        return self._phase

    @property
    def novelty_value(self) -> float:
        return self.novelty.values[self._phase]

    @property
    def physics(self):
        """The dm_control ``Physics`` of the current episode (rebuilt when the phase's value changes)."""
        return self._dm_env.physics

    @property
    def dm_env(self) -> control.Environment:
        return self._dm_env

    # --- gymnasium API -------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._random.seed(mt19937_seed(seed))
        self._phase = self._next_phase if self._external else self._clock.start_episode()
        self._dm_env = self._phases.env(self.novelty_value)
        timestep = self._dm_env.reset()
        self._needs_reset = False
        return self._flatten(timestep.observation), self._info()

    def step(self, action):
        if self._needs_reset:
            # dm_control would silently start a new episode here, outside the phase bookkeeping.
            raise RuntimeError("NovControlEnv.step called before reset or after the episode ended; call reset()")
        timestep = self._dm_env.step(np.asarray(action, dtype=np.float64))
        if not self._external:
            self._clock.record_steps(1)
        terminated = truncated = False
        if timestep.last():
            self._needs_reset = True
            terminated = timestep.discount == 0
            truncated = not terminated
        return self._flatten(timestep.observation), float(timestep.reward), terminated, truncated, self._info()

    def render(self):
        if self.render_mode is None:
            return None
        height, width = self.render_size
        try:
            return self._dm_env.physics.render(height=height, width=width, camera_id=self.camera_id)
        except Exception as err:  # the GL backend is only touched here; say how to fix it
            raise RuntimeError(
                f"rendering failed with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} ({type(err).__name__}: {err}); "
                "set MUJOCO_GL to a working backend ('egl' or 'osmesa' headless, 'glfw' with a display) "
                "before dm_control is first imported"
            ) from err

    def close(self):
        self._phases.close()
        super().close()

    # --- helpers -------------------------------------------------------------------------------------------
    def _flatten(self, observation) -> np.ndarray:
        parts = [np.asarray(observation[key], dtype=np.float64).ravel() for key in self._obs_keys]
        return np.concatenate(parts).astype(np.float32)

    def _info(self) -> dict:
        return {
            "phase": phase_name(self._phase, self.novelty.num_novelties),
            "novelty_phase": self._phase,
            "novelty_value": self.novelty_value,
        }
