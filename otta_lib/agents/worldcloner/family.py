"""The WorldCloner family for the runner: PPO with WorldCloner's rule model, detector and imagination (Ch. 6).

Two agents: ``worldcloner`` (the method, η = 0.6 real data after a detection) and ``worldcloner-real``, its
imagination ablation: the same agent adapting on real data only (η = 1), so that a comparison of the two isolates
what the imagined rollouts do.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from otta_lib.agents import envs
from otta_lib.agents.ppo import PPOConfig
from otta_lib.agents.sb3 import SB3Agent  # WorldCloner's config already needs SB3: nothing to keep light here


@dataclass(frozen=True)
class WorldClonerAgentConfig:
    """PPO's hyper-parameters and WorldCloner's own settings."""

    ppo: PPOConfig
    worldcloner: object  # a WorldClonerConfig


REAL_DATA_ONLY = "worldcloner-real"  # the imagination ablation: adapts with mix_ratio 1 (no imagined columns)


def make_config(spec) -> WorldClonerAgentConfig:
    from otta_lib.agents.worldcloner.agent import WorldClonerConfig

    agent, agent_kwargs = spec.agent, spec.agent_kwargs
    ppo = {f.name for f in fields(PPOConfig)}
    own = {f.name for f in fields(WorldClonerConfig)}
    unknown = set(agent_kwargs) - ppo - own
    if unknown:
        raise ValueError(f"unknown {agent} hyper-parameters {sorted(unknown)}; allowed: {sorted(ppo | own)}")
    own_kwargs = {k: v for k, v in agent_kwargs.items() if k in own}
    if agent == REAL_DATA_ONLY:
        if own_kwargs.get("mix_ratio", 1.0) != 1.0:
            raise ValueError(f"{agent} adapts on real data only (mix_ratio 1); got mix_ratio="
                             f"{own_kwargs['mix_ratio']!r}: use agent 'worldcloner' for another mix")
        own_kwargs["mix_ratio"] = 1.0
    return WorldClonerAgentConfig(PPOConfig.from_dict({k: v for k, v in agent_kwargs.items() if k in ppo}),
                                  WorldClonerConfig(**own_kwargs))


def check(spec) -> None:
    if spec.is_control:
        raise ValueError("WorldCloner needs a symbolic grid state; it does not run on dm_control novelties")


def build(spec, config: WorldClonerAgentConfig):
    from otta_lib.agents.worldcloner.agent import make_worldcloner

    venv, model, monitor = make_worldcloner(spec, config.ppo, config.worldcloner, envs.env_kwargs(spec))
    return WorldClonerAgent(model, venv, config.ppo.minibatches_per_epoch(spec.n_envs), callbacks=[monitor])


def make_eval_env(spec, config: WorldClonerAgentConfig):
    return envs.make_eval_env(spec, envs.flat_image_wrappers())


class WorldClonerAgent(SB3Agent):
    """The SB3 WorldCloner PPO and its monitor; the table gains the detection and mode columns."""

    def finish(self, table):
        return with_detections(table, self.callbacks[0].detections)


def with_detections(table, detections: list[dict]):
    """WorldCloner's extra columns: the env step and heuristic of the first detection at or after the injection
    (NaN and "" if none), and how many detections fired before the injection (false detections).

    The full list (env step, phase, heuristic of each detection) goes to ``table.attrs["detections"]``, which the
    runner writes into the manifest. When ``detections`` carries the monitor's mode record (``.modes``, a
    :class:`~otta_lib.agents.worldcloner.agent.ModeLog`), the real steps spent learning, frozen and adapting up
    to each episode's end become the cumulative columns ``steps_learning``, ``steps_frozen``, ``steps_adapting``,
    and the totals and mode switches go to ``table.attrs["modes"]`` (the manifest's ``modes``).
    """
    first_post = next((d for d in detections if d["phase"] != "pre"), None)
    table = table.assign(detection_step=np.nan if first_post is None else float(first_post["env_step"]),
                         detection_reason="" if first_post is None else first_post["reason"],
                         false_detections=int(sum(d["phase"] == "pre" for d in detections)))
    table.attrs["detections"] = list(detections)
    modes = getattr(detections, "modes", None)
    if modes is not None:
        through = modes.steps_through(table["env_step"].to_numpy())
        table = table.assign(**{f"steps_{mode}": counts for mode, counts in through.items()})
        table.attrs["modes"] = modes.as_dict()
    return table
