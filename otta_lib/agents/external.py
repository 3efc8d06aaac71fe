"""Agents from outside the package: the ``external`` family, which builds a user's agent from a factory.

A run of the family names its factory in ``agent_kwargs``: ``{"factory": "path/to/file.py:make" or
"package.module:make", "name": "my-agent"}``. :func:`build` calls the factory with an :class:`AgentTask` (the
spec's training vector env and what an agent may know of the run) and wraps what it returns in
:class:`ExternalAgent`, which checks the :class:`~otta_lib.agents.base.Agent` protocol as the run goes, so that
a broken agent fails with an error naming what is missing instead of deep inside the recorder. otta counts the
run itself rather than trusting the agent's reports (:mod:`otta_lib.agents.meter`), and ends a run that outlives
its wall-clock limit (:mod:`otta_lib.agents.deadline`). A file or module that raises on import, and a factory
that raises, are a :class:`ProtocolError` naming it and the error. The page an outsider reads is
``docs/agent_protocol.md``.

The factory is resolved again in every process that builds the agent (a pool worker, a Ray task): only its
reference travels with the spec, so a file path (or a module importable from the working directory) works with
every executor.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import numbers
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from otta_lib.agents import base, envs

FAMILY_AGENT = "external"  # the agent name every external run carries (its display name is agent_kwargs["name"])
PROTOCOL_PAGE = "docs/agent_protocol.md"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")  # a display name is also a folder name
REQUIRED = ("learn", "act", "updates")


class ProtocolError(ValueError):
    """A factory or the agent it built does not keep the agent protocol; the message names what is missing."""


@dataclass(frozen=True)
class AgentTask:
    """What a factory is given to build an agent for one run.

    ``venv`` is the run's training vector env (stable-baselines3 ``VecEnv`` API, ``n_envs`` sub-envs, the
    thesis's observation: NovGrid's flattened image, dm_control's state vector; metered, see
    :class:`~otta_lib.agents.meter.MeteredVecEnv`), with the novelty injected at a step the agent is not told; ``venv.phase`` is its current phase (0 before the injection), which
    ``recorder.step`` takes. ``seed`` seeds everything the agent draws (call ``venv.seed(seed)`` before the first
    reset, as SB3 does for its models). ``total_steps`` is the budget of real env steps, all sub-envs together.
    ``continuous`` is True on dm_control (``Box`` actions), False on NovGrid (``Discrete``).
    """

    venv: Any
    seed: int
    total_steps: int
    n_envs: int
    observation_space: Any
    action_space: Any
    continuous: bool


@dataclass(frozen=True)
class ExternalConfig:
    factory: str
    name: str


# --------------------------------------------------------------------------------------------------- factories
def _file_module(path: Path):
    """The module of a Python file, loaded once per process under a name unique to its path."""
    resolved = path.resolve()
    stem = re.sub(r"\W", "_", resolved.stem)
    name = f"otta_external_{stem}_{hashlib.sha1(str(resolved).encode()).hexdigest()[:8]}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, resolved)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # before exec: dataclasses and pickling look the module up while it runs
    try:
        spec.loader.exec_module(module)
    except (Exception, SystemExit) as err:  # SystemExit: a sys.exit() at import must not end otta
        del sys.modules[name]
        raise _import_error(str(path), err) from err
    except BaseException:
        del sys.modules[name]
        raise
    return module


def _import_error(what: str, err: BaseException) -> "ProtocolError":
    """One line naming the file or module whose import raised, and the error (its traceback stays chained)."""
    text = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
    return ProtocolError(f"importing {what} raised {text} (otta --debug shows where)")


def _is_path(target: str) -> bool:
    return target.endswith(".py") or "/" in target or os.sep in target


def parse_reference(reference) -> tuple[str, str]:
    """``(module or file, factory name)`` of ``"module:factory"`` or ``"path/to/file.py:factory"``."""
    if not isinstance(reference, str):
        raise ProtocolError(f"an agent factory is named by a string 'module:factory' or 'path/to/file.py:factory', "
                            f"got {reference!r}")
    target, sep, attr = reference.rpartition(":")
    if not sep or not target or not attr.isidentifier():
        raise ProtocolError(f"agent factory {reference!r}: expected 'module:factory' or 'path/to/file.py:factory' "
                            f"(e.g. examples/random_agent.py:make)")
    return target, attr


def load_factory(reference: str):
    """The callable ``reference`` names; a missing file, module or attribute, or one that is not callable, is a
    :class:`ProtocolError` naming it."""
    target, attr = parse_reference(reference)
    if _is_path(target):
        path = Path(target)
        if not path.is_file():
            raise ProtocolError(f"agent factory {reference!r}: no such file {target} (looked in {Path.cwd()})")
        module = _file_module(path)
    else:
        if os.getcwd() not in sys.path:  # as `python -m` does: a module beside the user is importable
            sys.path.insert(0, os.getcwd())
        try:
            module = importlib.import_module(target)
        except ModuleNotFoundError as err:
            if err.name and target.startswith(err.name):
                raise ProtocolError(f"agent factory {reference!r}: no module named {err.name!r} (give a file path "
                                    f"such as path/to/{target.split('.')[-1]}.py:{attr}, or install the module)"
                                    ) from None
            raise _import_error(target, err) from err
        except (Exception, SystemExit) as err:
            raise _import_error(target, err) from err
    factory = getattr(module, attr, None)
    if factory is None:
        defined = sorted(n for n, v in vars(module).items() if callable(v) and not n.startswith("_")
                         and getattr(v, "__module__", None) == module.__name__)
        raise ProtocolError(f"agent factory {reference!r}: {target} defines no {attr!r} (callables it defines: "
                            f"{defined})")
    if not callable(factory):
        raise ProtocolError(f"agent factory {reference!r}: {attr} is a {type(factory).__name__}, not callable")
    return factory


def default_name(reference: str) -> str:
    """The display name of an agent whose user gave none: its file's or module's last name (``a2c_agent``)."""
    target, _ = parse_reference(reference)
    return Path(target).stem if _is_path(target) else target.rsplit(".", 1)[-1]


def check_name(name) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise ProtocolError(f"agent name {name!r}: letters, digits, '_', '.' and '-' only, starting with a letter or "
                            f"digit (it names the agent's run folder)")
    return name


def check_agent(agent, reference: str) -> None:
    """A :class:`ProtocolError` naming which of ``learn``, ``act``, ``updates`` ``agent`` lacks (or has but not
    callable)."""
    missing = [m for m in REQUIRED if not callable(getattr(agent, m, None))]
    if missing:
        raise ProtocolError(f"agent factory {reference!r} returned a {type(agent).__name__}, not an agent: it lacks "
                            f"{', '.join(missing)} (an agent has learn(total_steps, recorder), act(observation, "
                            f"state, deterministic) and updates(); see {PROTOCOL_PAGE})")


# ---------------------------------------------------------------------------------------------------- checking
class ExternalAgent:
    """A user's agent behind the protocol checks; the runner sees only this.

    The agent learns in ``meter`` (:class:`~otta_lib.agents.meter.MeteredVecEnv`, its task's ``venv``) and reports
    to a :class:`~otta_lib.agents.meter.CheckedRecorder`: every action is checked against the action space, every
    report against what the env returned, and the episode table is made from the env's own record. After ``learn``
    it is an error if any check failed (even one the agent caught), if the agent never called ``recorder.step``,
    left steps unreported, finished no training episode (no metric could be computed), or stopped short of the
    step budget by otta's own count. ``act`` must return ``(action, state)``, ``updates`` a dict with an int
    ``policy_updates``. Every call into the agent's code runs under the run's ``deadline``
    (:class:`~otta_lib.agents.deadline.RunDeadline`).
    """

    def __init__(self, agent, meter, reference: str, name: str, deadline=None):
        from otta_lib.agents.deadline import RunDeadline

        self.agent, self.venv, self.reference, self.name = agent, meter, reference, name
        self.deadline = deadline if deadline is not None else RunDeadline(None, self.who)
        self._closed = False

    @property
    def who(self) -> str:
        return f"agent {self.name!r} ({self.reference})"

    def learn(self, total_steps: int, recorder) -> None:
        from otta_lib.agents.meter import CheckedRecorder

        checked = CheckedRecorder(recorder, self.venv, self.who)
        with self.deadline.inside("learn()"):
            self.agent.learn(total_steps, checked)
        who, real = self.who, self.venv.env_step
        violation = self.venv.violation or checked.violation
        if violation is not None:  # raised to the agent, which caught it and went on: the run still fails
            raise ProtocolError(str(violation)) from violation
        if checked.calls == 0:
            raise ProtocolError(f"{who} reported no episodes: learn() returned without calling recorder.step(env_step, "
                                f"rewards, dones, infos, phase) after its env steps (see {PROTOCOL_PAGE})")
        if self.venv.unreported:
            raise ProtocolError(f"{who} left its last {self.venv.unreported} venv.step calls unreported (env steps "
                                f"{real - self.venv.unreported * self.venv.num_envs} to {real}): call recorder.step "
                                f"after every venv.step")
        if not any(not row["eval"] for row in recorder.rows):
            raise ProtocolError(f"{who} reported no episodes: recorder.step was called {checked.calls} times up to env "
                                f"step {real}, but no done flag was ever true, so no training episode finished")
        if real < total_steps:
            raise ProtocolError(f"{who} stopped at env step {real} of its budget of {total_steps}: learn() must act "
                                f"until total_steps real env steps (all sub-envs together)")

    def act(self, observation, state, deterministic: bool):
        with self.deadline.inside("act()"):
            out = self.agent.act(observation, state, deterministic)
        if not isinstance(out, (tuple, list)) or len(out) != 2:
            raise ProtocolError(f"agent {self.name!r}: act() must return (action, state) -- state None for an agent "
                                f"without memory -- got {type(out).__name__}")
        return out

    def updates(self) -> dict[str, int]:
        with self.deadline.inside("updates()"):
            counters = self.agent.updates()
        if not isinstance(counters, dict) or "policy_updates" not in counters:
            raise ProtocolError(f"agent {self.name!r}: updates() must return a dict with 'policy_updates' (its gradient "
                                f"steps so far; 0 for an agent that does not learn), got {counters!r}")
        for key, value in counters.items():
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise ProtocolError(f"agent {self.name!r}: updates()[{key!r}] must be an int, got {value!r}")
        return counters

    def acting(self, mode: str):
        return base.acting(self.agent, mode)

    def finish(self, table):
        with self.deadline.inside("finish()"):
            table = base.finish(self.agent, table)
        # what the manifest keeps of the agent (the spec holds its factory and name): the code it ran
        table.attrs["external_agent"] = {"name": self.name, "factory": self.reference, **_source_of(self.reference)}
        return table

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            with self.deadline.inside("close()", cleanup=True):
                base.close(self.agent)
        finally:
            self.venv.close()


def _source_of(reference: str) -> dict:
    """The SHA-256 of the factory's file, so a manifest says which version of the user's code produced it."""
    target, _ = parse_reference(reference)
    path = Path(target) if _is_path(target) else None
    if path is None:
        module = sys.modules.get(target)
        path = Path(module.__file__) if module is not None and getattr(module, "__file__", None) else None
    if path is None or not path.is_file():
        return {}
    return {"source_sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


# ------------------------------------------------------------------------------------------------ the family API
def make_config(spec) -> ExternalConfig:
    kwargs = dict(spec.agent_kwargs)
    unknown = set(kwargs) - {"factory", "name"}
    if unknown:
        raise ValueError(f"unknown external hyper-parameters {sorted(unknown)}; allowed: ['factory', 'name']")
    if "factory" not in kwargs:
        raise ProtocolError("an external agent needs agent_kwargs={'factory': 'path/to/file.py:make', 'name': ...}")
    reference = kwargs["factory"]
    load_factory(reference)  # a missing or uncallable factory fails where the spec is made
    return ExternalConfig(reference, check_name(kwargs.get("name") or default_name(reference)))


def check(spec) -> None:
    """An external agent is given every task; whether it can act in it is its own business."""


def task_of(spec, venv) -> AgentTask:
    return AgentTask(venv=venv, seed=spec.seed, total_steps=spec.total_steps, n_envs=spec.n_envs,
                     observation_space=venv.observation_space, action_space=venv.action_space,
                     continuous=spec.is_control)


def build(spec, config: ExternalConfig) -> ExternalAgent:
    """The user's agent for ``spec``, built by its factory from an :class:`AgentTask` whose ``venv`` is the run's
    training env behind a :class:`~otta_lib.agents.meter.MeteredVecEnv`. The run's wall-clock limit
    (:func:`~otta_lib.agents.deadline.limit_from_env`) starts now and covers the factory too. An error the factory
    raises is a :class:`ProtocolError` naming the factory and the error (its traceback stays chained)."""
    from otta_lib.agents.deadline import RunDeadline, RunTimeoutError, limit_from_env
    from otta_lib.agents.meter import MeteredVecEnv

    who = f"agent {config.name!r} ({config.factory})"
    deadline = RunDeadline(limit_from_env(), who)
    factory = load_factory(config.factory)
    meter = MeteredVecEnv(envs.make_train_venv(spec), deadline)
    try:
        try:
            with deadline.inside(f"{parse_reference(config.factory)[1]}()"):
                agent = factory(task_of(spec, meter))
        except (ProtocolError, RunTimeoutError):
            raise
        except Exception as err:  # noqa: BLE001 -- the user's code: name it in one line, keep its traceback
            text = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
            raise ProtocolError(f"agent factory {config.factory!r} raised {text} while building the agent for "
                                f"{spec.run_id}") from err
        check_agent(agent, config.factory)
    except BaseException:
        meter.close()
        raise
    return ExternalAgent(agent, meter, config.factory, config.name, deadline)


def make_eval_env(spec, config: ExternalConfig):
    return envs.make_eval_env(spec)
