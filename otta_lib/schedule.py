"""When novelties take effect: injection points and the global clock that counts toward them.

A schedule is an ordered tuple of :class:`InjectionPoint`, one per novelty. Phase 0 is the source task; phase
``k`` is reached once the first ``k`` injection points have been reached, in order. The clock counts
*global* quantities, the way the thesis means them: with N environments stepped together, ``step`` counts the
transitions of all N, and ``episode`` numbers episodes in the order they start (ties inside one vector step
broken by sub-environment index). A phase only changes at an episode start, never half-way through an episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence


def _check_count(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be a non-negative integer, got {value!r} ({type(value).__name__})")
    if value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return value


@dataclass(frozen=True)
class InjectionPoint:
    """The first reset at or after global episode ``episode`` -- or global env step ``step`` -- starts the new phase.

    Exactly one of ``episode`` and ``step`` is given, as a non-negative ``int``. ``episode=k`` makes episode
    ``k`` (0-based, counted over all environments) the first post-novelty episode; ``step=n`` makes the first
    episode that starts after ``n`` or more environment steps the first post-novelty episode.
    """

    episode: int | None = None
    step: int | None = None

    def __post_init__(self):
        if (self.episode is None) == (self.step is None):
            raise ValueError(
                f"InjectionPoint needs exactly one of episode= or step=, got episode={self.episode!r}, step={self.step!r}"
            )
        if self.episode is not None:
            _check_count("InjectionPoint.episode", self.episode)
        else:
            _check_count("InjectionPoint.step", self.step)

    def reached(self, episodes_started: int, steps_taken: int) -> bool:
        """Whether an episode that starts now, after ``episodes_started`` episodes and ``steps_taken`` steps, is past it."""
        if self.episode is not None:
            return episodes_started >= self.episode
        return steps_taken >= self.step

    def __str__(self) -> str:
        return f"episode {self.episode}" if self.episode is not None else f"step {self.step}"


def as_injection_point(point) -> InjectionPoint:
    """Accept an :class:`InjectionPoint` or a ``{"episode": k}`` / ``{"step": n}`` mapping."""
    if isinstance(point, InjectionPoint):
        return point
    if isinstance(point, dict):
        unknown = set(point) - {"episode", "step"}
        if unknown:
            raise ValueError(f"unknown injection-point keys {sorted(unknown)}; allowed: 'episode', 'step'")
        return InjectionPoint(**point)
    raise ValueError(f"an injection point must be an InjectionPoint or a dict with 'episode' or 'step', got {point!r}")


def resolve_injection(injection=None, injection_episode=None, injection_step=None):
    """The injection point from whichever of the three keywords an env factory was given, or ``None`` if none.

    ``injection`` is an :class:`InjectionPoint`, a ``{"episode"|"step": n}`` dict or a sequence of them (one per
    novelty); ``injection_episode=k`` and ``injection_step=n`` are shorthands for a single point. Giving more than
    one is a ``ValueError``.
    """
    given = [v is not None for v in (injection, injection_episode, injection_step)]
    if sum(given) > 1:
        raise ValueError("give exactly one of injection=, injection_episode= or injection_step= "
                         f"(got injection={injection!r}, injection_episode={injection_episode!r}, "
                         f"injection_step={injection_step!r})")
    if injection_episode is not None:
        return InjectionPoint(episode=injection_episode)
    if injection_step is not None:
        return InjectionPoint(step=injection_step)
    if isinstance(injection, dict):
        return as_injection_point(injection)
    return injection


def phase_name(phase: int, num_novelties: int) -> str:
    """``pre`` for the source task, ``post`` after a single novelty, ``post1``, ``post2``, ... after a sequence."""
    if phase == 0:
        return "pre"
    return "post" if num_novelties == 1 else f"post{phase}"


class PhaseClock:
    """Counts global episodes and env steps, and tells the phase of each episode as it starts.

    The owner calls :meth:`start_episode` at every reset (in sub-environment index order when several reset
    in the same vector step) and :meth:`record_steps` after every transition. Pure bookkeeping: it never
    touches an environment, so one clock can serve one env or a whole vector of them.
    """

    def __init__(self, points: Sequence[InjectionPoint]):
        self.points = tuple(as_injection_point(p) for p in points)
        self.episodes_started = 0
        self.steps_taken = 0
        self.phase = 0

    @property
    def num_phases(self) -> int:
        return len(self.points) + 1

    def start_episode(self) -> int:
        """Phase of the episode that starts now; phases advance in schedule order and never go back."""
        while self.phase < len(self.points) and self.points[self.phase].reached(self.episodes_started, self.steps_taken):
            self.phase += 1
        self.episodes_started += 1
        return self.phase

    def record_steps(self, n: int = 1) -> None:
        self.steps_taken += n
