"""otta counts an external agent's run itself: :class:`MeteredVecEnv` and :class:`CheckedRecorder`.

A user's agent is handed a :class:`MeteredVecEnv` as its training env and a :class:`CheckedRecorder` as its
recorder. The meter checks every action against the action space and keeps what the env really returned (the
cumulative env steps, each sub-env's reward, done flag and info, the phase); the checked recorder holds the agent's
``recorder.step`` report against that record, refuses a report that disagrees, and records the run's episodes from
the meter's record, never from the report. So an agent cannot claim steps it did not make, or returns and episode
ends the env did not give, and the episode table is what the env did.

This guards against mistakes, not against malice: the agent runs in otta's process with the user's rights (see
the trust model in ``docs/agent_protocol.md``), so code set on it could reach around any wrapper. The meter offers
no public way around it: it is not an SB3 ``VecEnvWrapper`` (no ``venv`` attribute, ``unwrapped`` is itself), and
its ``env_method``/``set_attr`` refuse to step, reset or change the sub-envs behind its count.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NoReturn

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from otta_lib.agents.external import PROTOCOL_PAGE, ProtocolError

# env_method calls that would move the sub-envs (their step count, episode or phase) without the meter seeing it
_MOVING = frozenset({"step", "reset", "set_next_phase", "drive_phase_externally", "close"})


def _brief(values, limit: int = 8) -> str:
    """``values`` in one short line: ``[1e+09, 0]``, ``[True, False]``, the first ``limit`` of a long batch."""
    flat = np.asarray(values).ravel()
    shown = [str(bool(v)) if flat.dtype == bool else f"{v:.6g}" for v in flat[:limit]]
    return "[" + ", ".join(shown) + (", ..." if flat.size > limit else "") + "]"


def _show(action) -> str:
    """One sub-env's action as the agent wrote it: ``2.7``, ``True``, ``[2.]``."""
    return repr(action.item()) if isinstance(action, np.generic) else str(action)


def check_actions(actions, space: spaces.Space, n_envs: int) -> None:
    """A :class:`ProtocolError` naming the first sub-env action of the batch ``actions`` that is not in ``space``.

    ``Discrete`` takes integers in its range (a float such as 2.7 or a bool such as True is refused, not
    truncated); ``Box`` takes real numbers of its shape, finite and within its bounds (any float or int dtype:
    a float64 action in a float32 box is an action of the box). Other spaces: ``space.contains``.
    """
    try:
        batch = np.asarray(actions)
    except (TypeError, ValueError):  # a ragged batch, say
        raise ProtocolError(f"venv.step got {actions!r:.80} for {n_envs} sub-envs of {space}: it takes one action "
                            f"per sub-env, as an array") from None
    if isinstance(space, spaces.Discrete):
        if batch.shape != (n_envs,):
            _wrong_batch(batch, space, n_envs, (n_envs,))
        if not isinstance(actions, np.ndarray):  # numpy would turn [0, True] into ints: look at what was written
            for i, action in enumerate(actions):
                if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
                    _not_discrete(action, i, space)
        kind = batch.dtype.kind
        if kind in "iu":
            bad = (batch < space.start) | (batch >= space.start + space.n)
        elif kind == "f":
            bad = batch != np.floor(batch)  # name a value such as 2.7 before an integral 1.0
            bad = bad if bad.any() else np.ones(n_envs, dtype=bool)
        else:  # bool, str, object
            bad = np.ones(n_envs, dtype=bool)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            _not_discrete(batch[i], i, space)
        return
    if isinstance(space, spaces.Box):
        expected = (n_envs, *space.shape)
        if batch.shape != expected:
            _wrong_batch(batch, space, n_envs, expected)
        if batch.dtype.kind not in "iuf":
            bad = np.ones(n_envs, dtype=bool)
        else:
            rows = batch.reshape(n_envs, -1)
            bad = ~(np.isfinite(rows) & (rows >= space.low.ravel()) & (rows <= space.high.ravel())).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ProtocolError(f"venv.step: action {_show(batch[i])} of sub-env {i} is not in {space}: finite real "
                                f"numbers of shape {space.shape} within its bounds")
        return
    if batch.ndim == 0 or len(batch) != n_envs:
        _wrong_batch(batch, space, n_envs, (n_envs, *(space.shape or ())))
    for i, action in enumerate(actions):
        if not space.contains(action):
            raise ProtocolError(f"venv.step: action {_show(action)} of sub-env {i} is not in {space}")


def _not_discrete(action, i: int, space: spaces.Discrete) -> NoReturn:
    raise ProtocolError(f"venv.step: action {_show(action)} of sub-env {i} is not in {space}: an int in "
                        f"{space.start}..{space.start + space.n - 1} (a float or bool is not an action here)")


def _wrong_batch(batch: np.ndarray, space, n_envs: int, expected: tuple) -> NoReturn:
    got = (f"the scalar {_show(batch[()])}" if batch.ndim == 0 else
           f"{len(batch)} actions" if batch.ndim == 1 and len(expected) == 1 else f"actions of shape {batch.shape}")
    raise ProtocolError(f"venv.step got {got} for {n_envs} sub-envs of {space}: it takes one action per sub-env, "
                        f"an array of shape {expected}")


@dataclass(frozen=True)
class StepRecord:
    """What one ``venv.step`` really returned, as the meter copied it (the agent may change its arrays later)."""

    env_step: int
    rewards: np.ndarray
    dones: np.ndarray
    infos: tuple
    phase: int


class MeteredVecEnv(VecEnv):
    """The run's training vector env as its agent sees it: the same env (SB3 ``VecEnv`` API, ``phase``), counted.

    Every ``step`` first checks the actions (:func:`check_actions`), then keeps a :class:`StepRecord` of what the
    env returned; :meth:`take_record` hands the record of the one step since the last report to the
    :class:`CheckedRecorder`. A refusal is raised to the agent and also kept (:attr:`violation`), so an agent that
    catches it still fails its run. ``deadline`` (a :class:`~otta_lib.agents.deadline.RunDeadline`) is checked at
    every step, which ends an over-long run even where its limit cannot interrupt a call.
    """

    def __init__(self, venv, deadline=None):
        # Name-mangled rather than SB3's public ``venv``: the obvious path around the count (venv.venv.step) is
        # not there. See the module docstring for what this does and does not guard against.
        self.__venv = venv
        self.__deadline = deadline
        super().__init__(venv.num_envs, venv.observation_space, venv.action_space)
        self.env_step = 0
        self.violation: ProtocolError | None = None
        self._last: StepRecord | None = None
        self._unreported = 0

    @property
    def phase(self) -> int:
        """The vector env's current phase (0 before the injection): what ``recorder.step`` takes."""
        return self.__venv.phase

    def _refuse(self, message: str) -> NoReturn:
        error = ProtocolError(message)
        self.violation = self.violation or error
        raise error

    # --- the VecEnv API ------------------------------------------------------------------------------------
    def reset(self):
        observations = self.__venv.reset()
        self.reset_infos = self.__venv.reset_infos
        return observations

    def step_async(self, actions) -> None:
        if self.__deadline is not None:
            self.__deadline.check("venv.step")
        try:
            check_actions(actions, self.action_space, self.num_envs)
        except ProtocolError as error:
            self._refuse(str(error))
        self.__venv.step_async(actions)

    def step_wait(self):
        observations, rewards, dones, infos = self.__venv.step_wait()
        self.env_step += self.num_envs
        self._last = StepRecord(self.env_step, np.array(rewards, dtype=np.float64), np.array(dones, dtype=bool),
                                tuple(dict(info) for info in infos), int(self.__venv.phase))
        self._unreported += 1
        return observations, rewards, dones, infos

    def seed(self, seed=None):
        return self.__venv.seed(seed)

    def set_options(self, options=None) -> None:
        self.__venv.set_options(options)

    def close(self) -> None:
        self.__venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list:
        return self.__venv.get_attr(attr_name, indices)

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        self._refuse(f"venv.set_attr({attr_name!r}): the task's envs are otta's; an agent may read them "
                     f"(get_attr) but not change them")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        if method_name in _MOVING:
            self._refuse(f"venv.env_method({method_name!r}) would move the sub-envs behind otta's count of the "
                         f"run; use venv.step and venv.reset")
        return self.__venv.env_method(method_name, *method_args, indices=indices, **method_kwargs)

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return self.__venv.env_is_wrapped(wrapper_class, indices)

    def get_images(self):
        return self.__venv.get_images()

    # --- for the checked recorder --------------------------------------------------------------------------
    def take_record(self, who: str) -> StepRecord:
        """The record of the one ``venv.step`` made since the last call; none, or more than one, is refused."""
        unreported, self._unreported = self._unreported, 0
        if unreported == 0:
            self._refuse(f"{who} called recorder.step again without a venv.step since its last report (env step "
                         f"{self.env_step}): report each venv.step once (see {PROTOCOL_PAGE})")
        if unreported > 1:
            self._refuse(f"{who} called venv.step {unreported} times since its last recorder.step (env step "
                         f"{self.env_step} now): call recorder.step after every venv.step (see {PROTOCOL_PAGE})")
        return self._last

    @property
    def unreported(self) -> int:
        """``venv.step`` calls made since the last report."""
        return self._unreported


class CheckedRecorder:
    """The run's recorder as its agent sees it: ``step`` only, held to what the :class:`MeteredVecEnv` recorded.

    ``step(env_step, rewards, dones, infos, phase)`` must report the one ``venv.step`` since the last report, with
    the meter's cumulative env steps, the env's rewards and done flags, and its phase; anything else is a
    :class:`ProtocolError` naming both values (and kept in :attr:`violation`, so catching it does not help). The
    run's recorder is then given the meter's record: the episode table is what the env did. ``infos`` are not
    compared (an agent may add to them); the env's own are recorded.
    """

    def __init__(self, recorder, meter: MeteredVecEnv, who: str):
        self.__recorder, self.__meter, self.__who = recorder, meter, who
        self.calls = 0
        self.violation: ProtocolError | None = None

    def step(self, env_step, rewards, dones, infos, phase) -> None:
        try:
            record = self.__meter.take_record(self.__who)
            self._agree(record, env_step, rewards, dones, phase)
        except ProtocolError as error:
            self.violation = self.violation or error
            raise
        self.calls += 1
        self.__recorder.step(record.env_step, record.rewards, record.dones, record.infos, record.phase)

    def _agree(self, record: StepRecord, env_step, rewards, dones, phase) -> None:
        who, at = self.__who, record.env_step
        if _as_int(env_step) != record.env_step:
            raise ProtocolError(f"{who} reported env_step {env_step!r} after its vector env had made {at} env steps "
                                f"({self.__meter.num_envs} per venv.step): env_step is the cumulative count of real "
                                f"env steps, all sub-envs together")
        reported = _as_array(rewards, np.float64, record.rewards.shape)
        if reported is None or not _same_rewards(reported, record.rewards):
            raise ProtocolError(f"{who} reported rewards {_brief_any(rewards)} at env step {at}, but the env returned "
                                f"{_brief(record.rewards)} (pass rewards, dones and infos as venv.step returned them)")
        reported = _as_array(dones, bool, record.dones.shape)
        if reported is None or not np.array_equal(reported, record.dones):
            raise ProtocolError(f"{who} reported dones {_brief_any(dones)} at env step {at}, but the env returned "
                                f"{_brief(record.dones)} (pass rewards, dones and infos as venv.step returned them)")
        if _as_int(phase) != record.phase:
            raise ProtocolError(f"{who} reported phase {phase!r} at env step {at}, but the env was in phase "
                                f"{record.phase} (pass venv.phase)")


def _same_rewards(reported: np.ndarray, real: np.ndarray) -> bool:
    """Equal, up to a float32 round trip (np.allclose costs ten times this on every step)."""
    return np.array_equal(reported, real) or bool(np.all(np.abs(reported - real) <= 1e-6 * np.abs(real)))


def _as_int(value) -> int | None:
    if isinstance(value, (bool, np.bool_)):
        return None
    try:
        as_int = int(value)
    except (TypeError, ValueError, OverflowError):
        return None
    return as_int if as_int == value else None


def _as_array(values, dtype, shape) -> np.ndarray | None:
    try:
        array = np.asarray(values, dtype=dtype)
    except (TypeError, ValueError):
        return None
    return array if array.shape == shape else None


def _brief_any(values) -> str:
    try:
        return _brief(values)
    except (TypeError, ValueError):
        return repr(values)[:80]
