"""The episode table of a run, recorded while any agent learns: :class:`EpisodeRecorder`.

An agent calls :meth:`EpisodeRecorder.step` after every step of its training vector env. The recorder keeps one
row per finished training episode (all sub-envs, counted globally) and plays the evaluations itself: every
``spec.eval_every`` env steps, and once as soon as the first post-novelty episode starts -- before any update on
post-novelty data, which is what resilience and one-shot performance need. An evaluation plays
``spec.eval_episodes`` deterministic and as many stochastic episodes of the current phase with the agent's
:meth:`~otta_lib.agents.base.Agent.act`, in a separate env, without learning.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np
import pandas as pd

from otta_lib import seeding
from otta_lib.agents import base
from otta_lib.experiments import storage

_ROW = ["episode", "env_step", "phase", "ret", "length", "policy_updates", "wall_s", "eval", "eval_mode"]


class StopTraining(Exception):
    """Raised by :meth:`EpisodeRecorder.step` when its ``stop_when`` says the run has shown what it ran for; the
    caller of ``agent.learn`` catches it and keeps the table recorded so far (:func:`runner.train` does)."""


class BarWatch:
    """A ``stop_when`` for pilots: ``reached_step`` is the first env step at which the mean return of the last
    ``window`` training episodes is at least ``bar``; the run then goes on for ``hold`` more env steps (an int, or
    a function of ``reached_step``) to show whether it holds, and stops there."""

    def __init__(self, bar: float, window: int, hold):
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
            raise ValueError(f"BarWatch window must be an int >= 1 (training episodes), got {window!r}")
        if not callable(hold) and (isinstance(hold, bool) or not isinstance(hold, (int, np.integer)) or hold < 0):
            raise ValueError(f"BarWatch hold must be an int >= 0 (env steps) or a function of the reached step, "
                             f"got {hold!r}")
        self.bar, self.window, self.hold = float(bar), int(window), hold
        self.reached_step: int | None = None
        self._last = deque(maxlen=self.window)  # the last ``window`` training returns, read once each
        self._seen = 0

    def __call__(self, recorder: "EpisodeRecorder") -> bool:
        for row in recorder.rows[self._seen:]:
            if not row["eval"]:
                self._last.append(row["ret"])
        self._seen = len(recorder.rows)
        step = recorder.env_step
        if self.reached_step is None and len(self._last) == self.window and np.mean(self._last) >= self.bar:
            self.reached_step = step
        if self.reached_step is None:
            return False
        hold = self.hold(self.reached_step) if callable(self.hold) else self.hold
        return step >= self.reached_step + hold


class EpisodeRecorder:
    """Rows of the episode table for ``spec``'s run of ``agent``, evaluated in ``eval_env``.

    ``policy_updates`` (and any other counter in ``agent.updates()``, such as Dreamer's ``world_model_updates``,
    which becomes its own column) is read when a row is written: the agent's own count of its gradient steps.
    ``stop_when`` (optional, e.g. a :class:`BarWatch`) is asked after every step, with the recorder; when it returns
    True the step raises :class:`StopTraining`.
    """

    def __init__(self, spec, agent, eval_env, progress: bool = True, stop_when=None):
        self.spec, self.agent, self.eval_env = spec, agent, eval_env
        self.stop_when = stop_when
        self.rows: list[dict] = []
        self._elapsed_before = 0.0  # wall time of the part of the run before a resume
        self._start = time.perf_counter()
        self._env_step = 0
        self._returns = np.zeros(spec.n_envs)
        self._lengths = np.zeros(spec.n_envs, dtype=np.int64)
        self._episodes = 0
        self._evals = 0
        self._next_eval = spec.eval_every or None
        self._evaluated_post = False
        self._bar = None
        if progress:
            from tqdm.auto import tqdm
            self._bar = tqdm(total=spec.total_steps, desc=spec.run_id, unit="step", leave=False)

    def step(self, env_step: int, rewards, dones, infos, phase: int) -> None:
        """One step of the training vector env: ``env_step`` real env steps so far (all sub-envs), each sub-env's
        reward and done flag, its info (``info["phase"]``, the phase its episode was played in) and the vector
        env's current phase (0 before the injection)."""
        if self._bar is not None:
            self._bar.update(env_step - self._env_step)
        self._env_step = int(env_step)
        self._returns += rewards
        self._lengths += 1
        for i in np.flatnonzero(dones):
            self.rows.append(self._row(infos[i]["phase"], self._returns[i], self._lengths[i], False, "",
                                       self._episodes))
            self._episodes += 1
            self._returns[i], self._lengths[i] = 0.0, 0
        if phase > 0 and not self._evaluated_post:
            self._evaluated_post = True
            self.evaluate(phase)
        if self._next_eval is not None and self._env_step >= self._next_eval:
            self._next_eval += self.spec.eval_every
            self.evaluate(phase)
        if self.stop_when is not None and self.stop_when(self):
            raise StopTraining

    @property
    def env_step(self) -> int:
        """Real env steps recorded so far (all sub-envs)."""
        return self._env_step

    def evaluate(self, phase: int) -> None:
        """``eval_episodes`` deterministic, then as many stochastic episodes of ``phase``."""
        for mode in ("deterministic", "stochastic"):
            for _ in range(self.spec.eval_episodes):
                with base.acting(self.agent, mode):
                    self._evaluate_episode(phase, mode)

    def _evaluate_episode(self, phase: int, mode: str) -> None:
        self.eval_env.get_wrapper_attr("set_next_phase")(phase)
        obs, info = self.eval_env.reset(seed=seeding.env_seed(self.spec.seed, seeding.EVAL, self._evals))
        done, ret, length, state = False, 0.0, 0, None
        while not done:
            action, state = self.agent.act(obs, state, deterministic=mode == "deterministic")
            obs, reward, terminated, truncated, _ = self.eval_env.step(action)
            ret, length, done = ret + reward, length + 1, terminated or truncated
        self.rows.append(self._row(info["phase"], ret, length, True, mode, self._evals))
        self._evals += 1

    def _row(self, phase, ret, length, evaluation, mode, episode) -> dict:
        updates = dict(self.agent.updates())
        return {"episode": episode, "env_step": self._env_step, "phase": phase, "ret": float(ret),
                "length": int(length), "policy_updates": int(updates.pop("policy_updates")),
                "wall_s": self._elapsed_before + time.perf_counter() - self._start, "eval": evaluation,
                "eval_mode": mode, **{name: int(value) for name, value in updates.items()}}

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()

    def state_dict(self) -> dict:
        """Everything needed to go on recording after a resume (for agents that checkpoint)."""
        return {"rows": list(self.rows), "elapsed": self._elapsed_before + time.perf_counter() - self._start,
                "env_step": self._env_step, "returns": self._returns.copy(), "lengths": self._lengths.copy(),
                "episodes": self._episodes, "evals": self._evals, "next_eval": self._next_eval,
                "evaluated_post": self._evaluated_post}

    def load_state_dict(self, state: dict) -> None:
        self.rows = list(state["rows"])
        self._elapsed_before, self._start = state["elapsed"], time.perf_counter()
        self._env_step, self._episodes, self._evals = state["env_step"], state["episodes"], state["evals"]
        self._returns, self._lengths = state["returns"].copy(), state["lengths"].copy()
        self._next_eval, self._evaluated_post = state["next_eval"], state["evaluated_post"]
        if self._bar is not None:
            self._bar.update(self._env_step - self._bar.n)

    def table(self) -> pd.DataFrame:
        """The episode table: storage's columns, then any extra update counters the agent reports."""
        spec = self.spec
        extra = [c for c in dict.fromkeys(k for row in self.rows for k in row) if c not in _ROW]
        table = pd.DataFrame(self.rows, columns=_ROW + extra)
        meta = {"run_id": spec.run_id, "experiment": spec.experiment, "env_id": spec.env_id,
                "novelty": spec.novelty, "agent": spec.agent, "seed": spec.seed, "scale": spec.scale}
        for column, value in meta.items():
            table[column] = value
        table = table.astype({c: t for c, t in storage.COLUMNS.items() if t != "object"})
        table = table.astype({c: "int64" for c in extra})
        table = table[list(storage.COLUMNS) + extra]
        if self._elapsed_before:  # resumed: the manifest's wall clock must count the part before the resume too
            table.attrs["wall_s_before_resume"] = self._elapsed_before
        return table
