"""What the runner asks of an agent (:class:`Agent`) and of a family of agents (:class:`AgentFamily`).

The runner builds an agent for a :class:`~otta_lib.experiments.spec.RunSpec` through its family, hands it an
:class:`~otta_lib.experiments.recording.EpisodeRecorder` and lets it learn for the spec's env steps; the recorder
keeps the episode table and plays the evaluations with the agent's :meth:`Agent.act`. Nothing else about the
agent -- its framework, its replay, its updates -- is the runner's business.
"""

from __future__ import annotations

import contextlib
import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class Agent(Protocol):
    """A learner the runner can train through a novelty: three methods, and three optional hooks.

    - ``learn(total_steps, recorder)``: act and learn in the agent's training vector env (built for the spec, with
      the novelty injected at ``spec.pre_steps``) until ``total_steps`` real env steps (all sub-envs together);
      after every vector-env step call ``recorder.step(env_step, rewards, dones, infos, phase)``.
    - ``act(observation, state, deterministic)``: the action for one unbatched observation of the evaluation env
      and the recurrent state to pass with the next one (``state`` is None on an episode's first step; agents
      without memory return None). It must not learn or disturb the training env.
    - ``updates()``: the agent's own counters, ``{"policy_updates": n, ...}``: gradient steps of the policy, and
      any other counter (e.g. ``world_model_updates``) that becomes an episode-table column of the same name.

    Optional (see :func:`acting`, :func:`finish`, :func:`close` for what happens without them):

    - ``acting(mode)``: a context manager around an evaluation episode, ``mode`` "deterministic" or "stochastic"
      (NoisyNets uses its mean weights for the deterministic one).
    - ``finish(table)``: the episode table with the agent's extra columns; entries of ``table.attrs`` go to the
      run's manifest.
    - ``close()``: release the envs.
    """

    def learn(self, total_steps: int, recorder) -> None: ...

    def act(self, observation, state, deterministic: bool) -> tuple[Any, Any]: ...

    def updates(self) -> dict[str, int]: ...


def acting(agent, mode: str) -> contextlib.AbstractContextManager:
    """``agent.acting(mode)``, or no context at all for an agent without the hook."""
    hook = getattr(agent, "acting", None)
    return hook(mode) if hook is not None else contextlib.nullcontext()


def finish(agent, table):
    """``agent.finish(table)``, or the table as recorded."""
    hook = getattr(agent, "finish", None)
    return hook(table) if hook is not None else table


def close(agent) -> None:
    """``agent.close()``, if the agent has one."""
    hook = getattr(agent, "close", None)
    if hook is not None:
        hook()


@dataclass(frozen=True)
class Checkpoint:
    """Where and how often (every ``every`` env steps) a resumable agent saves all it needs to go on after a kill.

    An agent that can resume has ``resumable = True`` and takes ``learn(total_steps, recorder, checkpoint=...)``:
    it restores ``path`` if it exists (its own state, its envs' and the recorder's, ``recorder.state_dict()``)
    and goes on, so that a killed and resumed run gives the same episode table as an uninterrupted one.
    """

    path: Path
    every: int


@dataclass(frozen=True)
class AgentFamily:
    """Agents built by one module: its name, the agent names it builds and the module (imported on first use).

    The module defines ``make_config(spec)`` (the family's config dataclass for ``spec.agent``, validated from
    ``spec.agent_kwargs``, with defaults that may depend on the task and scale; unknown keys are an error naming
    the allowed ones), ``check(spec)`` (a ValueError if the agent cannot run the spec's
    task), ``build(spec, config)`` (an :class:`Agent` with its training envs) and ``make_eval_env(spec, config)``
    (the evaluation env, with the observation the agent learns from); optionally ``resolved_config(spec, config)``
    (see :meth:`resolved_config`).
    """

    name: str
    agents: tuple[str, ...]
    module: str

    def _module(self):
        return importlib.import_module(self.module)

    def make_config(self, spec):
        return self._module().make_config(spec)

    def check(self, spec) -> None:
        self._module().check(spec)

    def build(self, spec, config) -> Agent:
        return self._module().build(spec, config)

    def make_eval_env(self, spec, config):
        return self._module().make_eval_env(spec, config)

    def resolved_config(self, spec, config) -> dict:
        """What ``build`` resolves beyond ``config`` (defaults it looks up when it builds the agent, such as chapter
        4's calibrated β), as a dict the run's manifest records: the module's ``resolved_config(spec, config)``,
        or ``{}`` for a family whose config dataclass holds everything it builds from."""
        hook = getattr(self._module(), "resolved_config", None)
        return {} if hook is None else hook(spec, config)
