"""The OTTA suite: one task per novelty category the thesis studies, each the task of a stored study.

Each task is a study's task (its experiment in :data:`otta_lib.experiments.presets.EXPERIMENTS`) and the suite
takes every setting of a run from that study's preset at the suite's scale -- grid, budgets, ``n_envs``,
evaluation schedule, episode limit, seeds -- by building the study's own specs for its baseline and replacing only
the agent. So an agent's runs differ from the study's stored runs in the agent alone, seed for seed (a run's env
streams derive from its seed), and the report card compares like with like. When a study's preset changes, the
suite follows it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from otta_lib.agents import BASELINE

EXPERIMENT = "evaluate"  # the experiment every suite run belongs to (its shard's `experiment` column)
SUITES = ("smoke", "small", "paper")  # the scales of the studies' presets


@dataclass(frozen=True)
class SuiteTask:
    """One task of the suite: a novelty ``category``, the ``study`` whose stored runs it is compared with, and its
    ``novelty`` there (``None``: the study's dm_control novelty at the suite's scale, which is cartpole at smoke and
    small and the thesis's walker at paper)."""

    category: str
    study: str
    novelty: str | None
    why: str


TASKS = (
    SuiteTask("delta", "exploration", "DoorKeyChange",
              "the blue key opens the door instead of the yellow one: the old solution stops working"),
    SuiteTask("barrier", "exploration", "LavaNotSafe",
              "lava becomes deadly on the path the agent had learned to walk through it"),
    # Chapter 6's study, so that WorldCloner (and DreamerV2, once its runs exist) stand beside the agent
    SuiteTask("shortcut", "worldcloner", "LavaProof",
              "lava becomes safe: the old path still works and a shorter one opens (read by shortcut discovery)"),
    SuiteTask("physics", "exploration", None,
              "a dm_control body changes (the cartpole's pole lengthens; the walker's thigh at paper scale)"),
)


def _check_suite(suite: str) -> str:
    if suite not in SUITES:
        raise ValueError(f"unknown suite {suite!r}; allowed: {list(SUITES)}")
    return suite


def study_specs(task: SuiteTask, suite: str) -> list:
    """The study's specs of ``task`` at scale ``suite`` for every agent of the study, one per agent and seed."""
    from otta_lib.experiments.presets import sweep

    specs = sweep(task.study, _check_suite(suite))
    if task.novelty is None:
        specs = [s for s in specs if s.is_control]
        novelties = sorted({s.novelty for s in specs})
        if len(novelties) != 1:
            raise ValueError(f"{task.study} at {suite} scale has dm_control novelties {novelties}; the suite's "
                             f"physics task needs exactly one")
        return specs
    specs = [s for s in specs if s.novelty == task.novelty]
    if not specs:
        raise ValueError(f"{task.study} at {suite} scale has no {task.novelty} runs")
    return specs


def novelty_of(task: SuiteTask, suite: str) -> str:
    return task.novelty or study_specs(task, suite)[0].novelty


def baseline_specs(task: SuiteTask, suite: str) -> list:
    """The study's baseline (PPO) specs of ``task``: the template of the agent's runs, seed by seed."""
    return [s for s in study_specs(task, suite) if s.agent == BASELINE]


def suite_specs(suite: str, factory: str, name: str) -> list:
    """The agent's specs for the whole suite: every task at every seed of its study, seed-major (every task at
    the first seed first), so a partial sweep covers the tasks evenly."""
    from otta_lib.agents.external import FAMILY_AGENT

    per_task = [baseline_specs(task, suite) for task in TASKS]
    kwargs = {"factory": factory, "name": name}
    specs = []
    for index in range(max(len(t) for t in per_task)):
        specs += [replace(t[index], experiment=EXPERIMENT, agent=FAMILY_AGENT, agent_kwargs=kwargs)
                  for t in per_task if index < len(t)]
    return specs


# The fields that make a run of the agent comparable with a study's run: everything but the agent and study.
COMPARABLE = ("novelty", "env", "size", "pre_steps", "post_steps", "scale", "n_envs", "eval_every",
              "eval_episodes", "max_episode_steps")


def setting(spec) -> dict:
    """What must be equal between an agent's run and a reference run for the card to compare them."""
    values = spec.as_dict() if hasattr(spec, "as_dict") else dict(spec)
    return {k: values.get(k) for k in COMPARABLE}
