"""The exploration family for the runner: PPO and PPO + one of Chapter 4's methods (and their legacy controls).

``agent_kwargs`` mixes PPO's hyper-parameters (:class:`~otta_lib.agents.ppo.PPOConfig`) and the method's own
settings (its config class in :data:`~otta_lib.agents.exploration.METHODS`); :func:`make_config` splits them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from otta_lib.agents import envs
from otta_lib.agents.exploration import env_wrappers, make_agent, parse_agent
from otta_lib.agents.ppo import PPOConfig


@dataclass(frozen=True)
class ExplorationAgentConfig:
    """PPO's hyper-parameters and the method's settings as given (``beta``, ``normalise``, ...; validated)."""

    ppo: PPOConfig
    settings: dict


def make_config(spec) -> ExplorationAgentConfig:
    agent, agent_kwargs = spec.agent, spec.agent_kwargs
    method = parse_agent(agent)[0]
    ppo = {f.name for f in fields(PPOConfig)}
    own = set() if method.config_class is None else {f.name for f in fields(method.config_class)}
    unknown = set(agent_kwargs) - ppo - own
    if unknown:
        raise ValueError(f"unknown {agent} hyper-parameters {sorted(unknown)}; allowed: {sorted(ppo | own)}")
    settings = {k: v for k, v in agent_kwargs.items() if k in own}
    method.make_config(**settings)  # validates the values
    return ExplorationAgentConfig(PPOConfig.from_dict({k: v for k, v in agent_kwargs.items() if k in ppo}), settings)


def resolved_config(spec, config: ExplorationAgentConfig) -> dict:
    """The method's whole config as ``build`` makes it (every field, defaults included) and, for an intrinsic
    method, the β and normalisation it resolves from its preset (module constants such as ``CALIBRATED_BETA``,
    which ``settings`` does not show); ``{}`` for plain PPO."""
    method = parse_agent(spec.agent)[0]
    if method.config_class is None:
        return {}
    method_config = method.make_config(**config.settings)
    out = {"method": asdict(method_config)}
    if hasattr(method_config, "resolved_beta"):
        out.update(beta=method_config.resolved_beta, normalise=method_config.resolved_normalise)
    return out


def check(spec) -> None:
    """Every exploration agent runs on every NovGrid and dm_control task."""


def _wrappers(spec, config: ExplorationAgentConfig) -> tuple:
    """The task's observation, then what the method needs of it (DIAYN: the skill)."""
    return envs.observation_wrappers(spec) + env_wrappers(spec.agent, **config.settings)


def build(spec, config: ExplorationAgentConfig):
    from otta_lib.agents.sb3 import SB3Agent

    venv = envs.make_train_venv(spec, _wrappers(spec, config))
    model = make_agent(spec.agent, venv, config.ppo, spec.seed, **config.settings)
    return SB3Agent(model, venv, config.ppo.minibatches_per_epoch(spec.n_envs))


def make_eval_env(spec, config: ExplorationAgentConfig):
    return envs.make_eval_env(spec, _wrappers(spec, config))
