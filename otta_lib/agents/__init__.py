"""Agents, in one registry of families (:data:`FAMILIES`): PPO and Chapter 4's exploration methods (SB3),
WorldCloner (Chapter 6) and Dreamer (V3, and V2 for Chapter 6; Chapter 5's DOPS and Chapter 7's BWM / BWM+O /
CBWM are its variants). :mod:`otta_lib.agents.base` says what a family and an agent are; the runner and :class:`~otta_lib.experiments.spec.RunSpec` know agents only through it.

Importing this package loads no framework: a family's module is imported when one of its agents is built.
"""

from __future__ import annotations

from otta_lib.agents.base import Agent, AgentFamily
from otta_lib.agents.exploration import agent_names as _exploration_agents

FAMILIES: dict[str, AgentFamily] = {family.name: family for family in (
    AgentFamily("exploration", tuple(_exploration_agents(legacy=True)), "otta_lib.agents.exploration.family"),
    AgentFamily("worldcloner", ("worldcloner", "worldcloner-real"), "otta_lib.agents.worldcloner.family"),
    AgentFamily("dreamer", ("dreamerv3", "dreamerv2", "dreamerv3-cr", "dops", "bwm", "bwm-o", "cbwm"),
                "otta_lib.agents.dreamer.family"),
    # a user's agent from its own file or module (agent_kwargs: factory, name); see docs/agent_protocol.md
    AgentFamily("external", ("external",), "otta_lib.agents.external"),
)}
BASELINE = "ppo"  # the thesis's baseline: the agent of a run that names none


def agent_names() -> list[str]:
    """Every agent a run can name, family by family."""
    return [agent for family in FAMILIES.values() for agent in family.agents]


def get_family(agent: str) -> AgentFamily:
    """The family that builds ``agent``; an unknown name is an error listing the allowed ones."""
    for family in FAMILIES.values():
        if agent in family.agents:
            return family
    raise ValueError(f"unknown agent {agent!r}; allowed: {agent_names()}")


__all__ = ["BASELINE", "FAMILIES", "Agent", "AgentFamily", "agent_names", "get_family"]
