"""The NovGrid wrapper: injects a novelty -- or a sequence of them -- into any MiniGrid environment."""

from __future__ import annotations

import copy
import functools
from typing import Sequence

import gymnasium as gym
from minigrid.minigrid_env import MiniGridEnv

from otta_lib.novgrid.catalogue import Novelty, get_novelty
from otta_lib.novgrid.symbolic import SymbolicLayout, symbolic_state
from otta_lib.schedule import InjectionPoint, PhaseClock, as_injection_point, phase_name


def _as_points(injection, count: int) -> tuple[InjectionPoint, ...]:
    if isinstance(injection, (InjectionPoint, dict)):
        injection = [injection]
    points = tuple(as_injection_point(p) for p in injection)
    if len(points) != count:
        raise ValueError(f"{count} novelties need {count} injection points, got {len(points)}: {points}")
    return points


class NoveltyInjection(gym.Wrapper):
    """Wraps a MiniGrid env so that each novelty takes effect from its injection point on.

    ``novelties`` is a sequence of :class:`~otta_lib.novgrid.catalogue.Novelty` (or names) and ``injection``
    one :class:`~otta_lib.schedule.InjectionPoint` per novelty (a single point for a single novelty). Phase 0
    runs every novelty's ``before`` setting; phase ``k`` runs the ``after`` setting of the first ``k``. The
    phase changes only at a reset -- the first reset at or after the injection point -- so an episode never
    changes task half-way; ``info["phase"]`` (``"pre"``, ``"post"``, or ``"post1"``... for a sequence) and
    ``info["novelty_phase"]`` say which phase each step belongs to.

    On its own the wrapper counts its own episodes and steps. In a vector env, wrap the vector env with
    :mod:`otta_lib.vector`'s wrappers, which count over all sub-environments and drive the phase through
    :meth:`drive_phase_externally` / :attr:`next_phase`.

    The novelties are checked against the env at construction, on a copy: one that cannot apply (DoorKeyChange
    in a grid without a door) raises a ``ValueError`` naming the novelty and what is missing.

    The wrapped env can be pickled and deep-copied at any point, mid-episode included: the copy carries its phase,
    clock, step rules' episode state and RNG, and continues exactly as the original would.
    """

    def __init__(self, env: gym.Env, novelties: Sequence[Novelty | str] | Novelty | str,
                 injection: InjectionPoint | dict | Sequence[InjectionPoint | dict]):
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, MiniGridEnv):
            raise ValueError(f"NoveltyInjection wraps MiniGrid envs; got {type(base).__name__}")
        if env.observation_space != base.observation_space:
            raise ValueError("wrap the MiniGrid env with NoveltyInjection before any observation wrapper "
                             f"(got observation space {env.observation_space})")
        if hasattr(base, "_novgrid_grid_settings"):
            raise ValueError("this env is already wrapped by NoveltyInjection; give one NoveltyInjection the whole "
                             "sequence of novelties instead")
        if isinstance(novelties, (str, Novelty)):
            novelties = [novelties]
        self.novelties = tuple(get_novelty(n) for n in novelties)
        if not self.novelties:
            raise ValueError("NoveltyInjection needs at least one novelty")
        self.injection_points = _as_points(injection, len(self.novelties))
        self._phase_settings = self._settings_per_phase()
        self._clock = PhaseClock(self.injection_points)
        self._external = False
        self.next_phase = 0
        self.phase = None
        # The step rules of the current episode as plain data, (rule, setting, episode state) with the first
        # novelty outermost; None until the first reset. Data rather than a chain of closures, so that a pickled
        # or deep-copied env steps its own base env (a copied closure would still step the original's).
        self._step_links: tuple[tuple, ...] | None = None
        self.symbolic_layout = self._check_and_layout()
        # Grid rules edit the grid inside generation (NovGrid's "post-novelty _gen_grid"), so the observation
        # that reset renders is already of the edited grid and nothing is rendered twice. The replacement is a
        # small object holding the env, not a bound method or closure: it deep-copies and pickles with the env.
        base._novgrid_grid_settings = []
        base._gen_grid = _GridGeneration(base)

    # ------------------------------------------------------------------ phases
    def _settings_per_phase(self) -> list[list[tuple]]:
        rules = list(dict.fromkeys(n.rule for n in self.novelties))
        phases = []
        for k in range(len(self.novelties) + 1):
            settings = []
            for rule in rules:
                touching = [i for i, n in enumerate(self.novelties) if n.rule == rule]
                done = [i for i in touching if i < k]
                value = self.novelties[done[-1]].after if done else self.novelties[touching[0]].before
                settings.append((rule, value))
            phases.append(settings)
        return phases

    def _check_and_layout(self) -> SymbolicLayout:
        probes = []
        for phase, settings in enumerate(self._phase_settings):
            probe = copy.deepcopy(self.unwrapped)
            probe.reset(seed=0)
            for rule, setting in settings:
                try:
                    rule.check(probe, setting)
                except ValueError as err:
                    names = [n.name for n in self.novelties if n.rule == rule]
                    raise ValueError(f"novelty {'/'.join(names)} cannot apply to {type(probe).__name__} "
                                     f"in phase {phase_name(phase, len(self.novelties))}: {err}") from None
                if rule.kind == "grid":
                    rule.on_reset(probe, setting)
            probes.append(probe)
        return SymbolicLayout.from_envs(probes)

    def drive_phase_externally(self) -> None:
        """Stop counting episodes and steps here: every reset starts phase :attr:`next_phase` instead."""
        self._external = True

    def set_next_phase(self, phase: int) -> None:
        """The phase the next reset starts (only used once :meth:`drive_phase_externally` was called)."""
        self.next_phase = phase

    @property
    def phase_name(self) -> str:
        return phase_name(self.phase, len(self.novelties))

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed=None, options=None):
        phase = self.next_phase if self._external else self._clock.start_episode()
        if not 0 <= phase < len(self._phase_settings):
            raise ValueError(f"phase {phase!r} is out of range 0..{len(self._phase_settings) - 1}")
        base = self.unwrapped
        settings = self._phase_settings[phase]
        base._novgrid_grid_settings = [(rule, setting) for rule, setting in settings
                                       if rule.kind == "grid" and not rule.is_default(setting)]
        obs, info = self.env.reset(seed=seed, options=options)
        self.phase = phase
        # Step rules wrap MiniGrid's step, the first novelty outermost; rules at MiniGrid's own setting are left
        # out, so a source task without step novelties runs MiniGrid's step directly.
        self._step_links = tuple((rule, setting, rule.new_episode_state()) for rule, setting in settings
                                 if rule.kind == "step" and not rule.is_default(setting))
        info["phase"], info["novelty_phase"] = self.phase_name, phase
        return obs, info

    def step(self, action):
        if self._step_links is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        # MiniGrid and the rules compare actions with plain ints: a numpy integer == an IntEnum costs microseconds
        # each time, and SB3's vector envs step with numpy integers.
        action = int(action)
        if self._step_links:
            obs, reward, terminated, truncated, info = self._step_link(0, action)
        else:
            obs, reward, terminated, truncated, info = self.env.step(action)
        if not self._external:
            self._clock.record_steps(1)
        info["phase"], info["novelty_phase"] = self.phase_name, self.phase
        return obs, reward, terminated, truncated, info

    def _step_link(self, index: int, action: int):
        """Step through the rules from link ``index`` inward; past the last link, the wrapped env's step."""
        if index == len(self._step_links):
            return self.env.step(action)
        rule, setting, state = self._step_links[index]
        return rule.step(self.unwrapped, setting, state, action, functools.partial(self._step_link, index + 1))

    # ------------------------------------------------------------------ symbolic state
    def symbolic_state(self) -> dict:
        """The current symbolic state as a dict (see :mod:`otta_lib.novgrid.symbolic`)."""
        return symbolic_state(self.unwrapped)

    def symbolic_features(self):
        """The current symbolic state as this env's fixed-length ``int32`` vector."""
        return self.symbolic_layout.features(self.unwrapped)


class _GridGeneration:
    """The base env's own ``_gen_grid`` followed by the grid rules of the phase that is starting.

    Installed as the instance's ``_gen_grid``. It holds the env (a reference cycle that ``pickle`` and
    ``copy.deepcopy`` both restore), so a copy of the env generates its own grid.
    """

    def __init__(self, env: MiniGridEnv):
        self.env = env

    def __call__(self, width: int, height: int) -> None:
        env = self.env
        type(env)._gen_grid(env, width, height)
        for rule, setting in env._novgrid_grid_settings:
            rule.on_reset(env, setting)
