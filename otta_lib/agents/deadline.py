"""A wall-clock limit on one run of a user's agent (``otta evaluate --run-timeout``): :class:`RunDeadline`.

The limit counts from the moment the run starts building its agent. It is enforced while otta is inside the
agent's code (:meth:`RunDeadline.inside`: the factory, ``learn`` with the evaluations it triggers, ``finish``,
``close``): in a process's main thread -- where every executor trains its runs -- an interval timer (``SIGALRM``)
raises :class:`RunTimeout` in whatever Python code is running, a ``time.sleep`` or a lock wait included, and
raises it again every second until the agent's code has returned, so an agent's ``except Exception`` does not
swallow it (it is a ``BaseException``). The run then fails with a :class:`RunTimeoutError` naming the limit and
where it struck; the runner records it in the run's manifest and the sweep releases its claim on the run.

What it cannot end: a call into C code that never returns to Python, and, outside a main thread, any call that
never returns (there the limit is checked at every ``venv.step``: :meth:`RunDeadline.check`).

The limit travels to the process that trains the run in the environment variable :data:`ENV_VAR` (seconds, or
``none``), which :func:`otta_lib.evaluation.evaluate` sets for its sweep: process workers inherit it, and so do the
workers of a Ray instance the sweep starts; on a Ray cluster set it on the nodes. It is not part of a run's spec:
changing it does not make finished runs stale.
"""

from __future__ import annotations

import math
import os
import re
import signal
import threading
import time

ENV_VAR = "OTTA_RUN_TIMEOUT"
DEFAULT = "12h"  # generous: the longest stored small-scale run (DreamerV2, chapter 6) took under 4 hours
_REPEAT_S = 1.0  # how often the limit strikes again while the agent's code keeps running after it
_CLEANUP_S = 30.0  # what close() gets after the limit has passed, to release what the agent built
_DURATION = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*([smh]?)\s*$")
_UNIT_S = {"": 1.0, "s": 1.0, "m": 60.0, "h": 3600.0}


class RunTimeout(BaseException):
    """Raised inside the agent's code when its run's limit has passed. A ``BaseException``, so that the agent's
    own ``except Exception`` lets it through; :meth:`RunDeadline.inside` turns it into :class:`RunTimeoutError`."""


class RunTimeoutError(RuntimeError):
    """A run ended by its wall-clock limit; the message names the agent, the limit and where it struck."""


def parse_duration(text: str) -> float | None:
    """Seconds of a duration written ``90``, ``2.5s``, ``30m`` or ``12h``; ``none`` for no limit."""
    if isinstance(text, str) and text.strip().lower() == "none":
        return None
    match = _DURATION.match(text) if isinstance(text, str) else None
    seconds = float(match[1]) * _UNIT_S[match[2]] if match else math.nan
    if not seconds > 0 or math.isinf(seconds):
        raise ValueError(f"{text!r} is not a duration: a positive number of seconds, or with a unit, e.g. 90, 2.5s, "
                         f"30m, 12h; or none for no limit")
    return seconds


def limit_from_env() -> float | None:
    """The run limit this process was given (:data:`ENV_VAR`), else :data:`DEFAULT`; a bad value is an error."""
    text = os.environ.get(ENV_VAR, DEFAULT)
    try:
        return parse_duration(text)
    except ValueError as err:
        raise ValueError(f"{ENV_VAR}: {err}") from None


def _seconds(limit: float) -> str:
    """``1.5 s``, ``90 s (1.5 min)``, ``43200 s (12 h)``."""
    if limit >= 3600:
        return f"{limit:g} s ({limit / 3600:.3g} h)"
    return f"{limit:g} s ({limit / 60:.3g} min)" if limit >= 60 else f"{limit:g} s"


class RunDeadline:
    """The wall-clock limit ``seconds`` (None: none) of one run of the agent ``who``, from now on."""

    def __init__(self, seconds: float | None, who: str):
        self.seconds, self.who = seconds, who
        self._end = None if seconds is None else time.monotonic() + seconds
        self._where: list[str] = []  # the calls otta is inside, outermost first
        self._struck_in: str | None = None
        self._armed = False
        self._previous_handler = None

    def inside(self, where: str, cleanup: bool = False) -> "_Inside":
        """A context for a call into the agent's code named ``where`` (``"learn()"``); the outermost one arms the
        limit for the time left (``cleanup``: at least :data:`_CLEANUP_S`, for ``close()``)."""
        return _Inside(self, where, cleanup)

    def check(self, where: str) -> None:
        """A :class:`RunTimeoutError` if the limit has passed (for code the timer cannot interrupt)."""
        if self._end is not None and time.monotonic() >= self._end:
            self._struck_in = where
            raise RunTimeoutError(self._message())

    def _message(self) -> str:
        where = f" in {self._struck_in}" if self._struck_in else ""
        return (f"{self.who} ran past its run's wall-clock limit of {_seconds(self.seconds)}{where}, and the run was "
                f"ended (otta evaluate --run-timeout sets the limit)")

    # --- the timer -----------------------------------------------------------------------------------------
    def _arm(self, cleanup: bool) -> None:
        left = self._end - time.monotonic()
        if cleanup:
            left = max(left, _CLEANUP_S)
        if left <= 0:
            self._struck_in = self._where[-1]
            raise RunTimeoutError(self._message())
        if threading.current_thread() is not threading.main_thread():
            return  # signals reach the main thread only; MeteredVecEnv's check() stands in
        self._previous_handler = signal.signal(signal.SIGALRM, self._strike)
        self._armed = True
        signal.setitimer(signal.ITIMER_REAL, left, _REPEAT_S)

    def _disarm(self) -> None:
        if not self._armed:
            return
        self._armed = False  # first: from here on a pending alarm is a no-op
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, self._previous_handler)

    def _strike(self, signum, frame) -> None:
        # Not inside the arming and disarming themselves: raised there it would escape with the timer still armed.
        # Passing costs nothing: the timer strikes again a second later, wherever the agent's code then runs.
        if not self._armed or (frame is not None and frame.f_code in _BOOKKEEPING):
            return
        self._struck_in = self._where[-1] if self._where else None
        raise RunTimeout()


class _Inside:
    """One call into the agent's code under a :class:`RunDeadline`; see :meth:`RunDeadline.inside`."""

    __slots__ = ("deadline", "where", "cleanup", "outermost")

    def __init__(self, deadline: RunDeadline, where: str, cleanup: bool):
        self.deadline, self.where, self.cleanup, self.outermost = deadline, where, cleanup, False

    def __enter__(self):
        deadline = self.deadline
        if deadline._end is None:
            return self
        self.outermost = not deadline._where
        deadline._where.append(self.where)
        if self.outermost:
            try:
                deadline._arm(self.cleanup)
            except BaseException:
                deadline._disarm()
                deadline._where.clear()
                raise
        return self

    def __exit__(self, exc_type, exc, tb):
        deadline = self.deadline
        if deadline._end is None:
            return False
        if not self.outermost:
            if deadline._where:
                deadline._where.pop()
            return False
        deadline._disarm()
        deadline._where.clear()
        if exc_type is not None and issubclass(exc_type, RunTimeout):
            raise RunTimeoutError(deadline._message()) from None
        return False


_BOOKKEEPING = frozenset(f.__code__ for f in (_Inside.__enter__, _Inside.__exit__, RunDeadline._arm,
                                              RunDeadline._disarm))
