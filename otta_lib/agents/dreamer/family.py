"""The Dreamer family for the runner: ``dreamerv3`` and ``dreamerv2`` (a configuration of the same code).

``agent_kwargs`` takes three keys of the family's own and any :class:`~.config.DreamerConfig` field as an
override (``size`` as a dict of :class:`~.config.ModelSize` fields):

- ``preset``: the size preset (default: the run's scale, ``smoke`` / ``small`` / ``paper``; V3 also ``xs``..``xl``);
- ``domain`` (``dreamerv2`` only): the column of V2's hyper-parameter table, ``atari`` (discrete) or ``dmc``
  (continuous); by default ``dmc`` on dm_control tasks and ``atari`` on NovGrid;
- ``observation``: ``vector`` (default; NovGrid's flattened 7×7×3 symbolic view, dm_control's state) or
  ``pixels`` (NovGrid only: the agent's partial view rendered as a 56×56 RGB image, 8-pixel tiles).

Agents of the family are :data:`VARIANTS`: each names its version (V3 or V2) and how it builds its seams (replay
selector, bottleneck, behaviour split, info fields kept in the replay) from the run's spec, its resolved
:class:`DreamerConfig` and its own ``agent_kwargs`` (the variant's ``options``, with their defaults). Chapter 5's
and 7's agents are variants like ``dreamerv3``: a new entry here and its name in ``otta_lib.agents.FAMILIES``.

A Dreamer run's episode table has, besides every run's columns and ``world_model_updates``, the agent's
diagnostics (:data:`~.agent.DIAGNOSTICS`: ``critic_value``, ``policy_entropy``, ``reward_bias_at_zero``,
``wm_loss``, ``critic_value_max``), each row reading the latest 50-update window that ended at or before its env step.

Runs that record the replay's diagnostics (:mod:`.diagnostics`: the variants with a replay mechanism,
``Variant.replay_diagnostics``, and every Dreamer run of a study in :data:`REPLAY_DIAGNOSTICS_STUDIES`, so that
chapter 5's uniform baseline is measured as its two rivals are) have the columns of
:data:`~.diagnostics.REPLAY_DIAGNOSTICS` too, window by window like the others, and their manifest has
``replay_visits_by_age``, the end-of-run visits of the stored steps binned by age
(:meth:`~.diagnostics.ReplayRecord.visits_by_age`). Other runs' tables and manifests are as they were before
these diagnostics existed (tests/test_agent_seam.py holds a plain DreamerV3's, bit for bit): a new column there
would break that reference, and the columns only mean something where replays are compared.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, fields
from typing import Callable

import numpy as np

from otta_lib.agents import envs
from otta_lib.agents.dreamer.config import DreamerConfig, ModelSize

OBSERVATIONS = ("vector", "pixels")
PIXEL_TILE = 8  # 7 tiles of the agent's view × 8 px = 56, which halves three times to 7
_OWN = ("preset", "domain", "observation")


def no_seams(spec, config, options) -> dict:
    """DreamerV3 / V2 as published: uniform replay, no bottleneck, actor and critic on every trajectory."""
    return {}


def no_wrappers(spec, options) -> tuple:
    """No env wrappers beyond the observation's."""
    return ()


@dataclass(frozen=True)
class Variant:
    """One agent of the family: its Dreamer ``version``, its own ``options`` (name -> default, set through
    ``agent_kwargs``), ``seams(spec, config, options) -> dict`` of :class:`~.agent.DreamerAgent` keyword
    arguments (``selector``, ``bottleneck``, ``behaviour_split``, ``info_fields``), the DreamerConfig fields it
    sets by default (``defaults``) and ``wrappers(spec, options) -> tuple`` of env wrappers it needs besides the
    observation's (chapter 7's concept labels), applied outside them."""

    version: str
    seams: Callable[..., dict] = no_seams
    options: dict = field(default_factory=dict)
    defaults: dict = field(default_factory=dict)   # DreamerConfig fields this variant sets (agent_kwargs override)
    wrappers: Callable[..., tuple] = no_wrappers
    replay_diagnostics: bool = False   # record :mod:`.diagnostics` in every run (else only in the studies below)


def curious_replay_seams(spec, config, options) -> dict:
    """Chapter 5's baseline: DreamerV3 replaying by Curious Replay's priority (its constants as ``cr_*``)."""
    from otta_lib.agents.dreamer.curious_replay import CuriousReplayConfig, CuriousReplaySelector

    constants = CuriousReplayConfig(c=options["cr_c"], beta=options["cr_beta"], alpha=options["cr_alpha"],
                                    eps=options["cr_eps"])
    return {"selector": CuriousReplaySelector(spec.n_envs, config.capacity // spec.n_envs, config.seq_len, constants)}


def dops_seams(spec, config, options) -> dict:
    """DOPS (thesis ch. 5): world-model batches of Curious Replay and uniform samples in exact counts (80/20 by
    default, ``dops_uniform``), and the actor / critic split of :class:`~.behaviour.DOPSSplit` (``dops_overlap``
    W); its critic's Huber loss is the variant's default ``critic_loss``."""
    from otta_lib.agents.dreamer.dops import DOPSSelector, DOPSSplit
    from otta_lib.agents.dreamer.replay import UniformSelector

    uniform = options["dops_uniform"]
    if not 0.0 <= uniform <= 1.0:
        raise ValueError(f"dops_uniform = {uniform!r} is the uniform share of a batch; it must be in [0, 1]")
    n_uniform = round(config.batch_size * uniform)
    prioritised = curious_replay_seams(spec, config, options)["selector"]
    selector = DOPSSelector([prioritised, UniformSelector(config.seq_len)],
                            [config.batch_size - n_uniform, n_uniform], size=prioritised.priority.size)
    return {"selector": selector, "behaviour_split": DOPSSplit(options["dops_overlap"], options["cr_alpha"])}


_CR_OPTIONS = {"cr_c": 1e4, "cr_beta": 0.7, "cr_alpha": 0.7, "cr_eps": 0.01}

VARIANTS: dict[str, Variant] = {
    "dreamerv3": Variant("v3"),
    "dreamerv2": Variant("v2"),
    "dreamerv3-cr": Variant("v3", curious_replay_seams, options=dict(_CR_OPTIONS), replay_diagnostics=True),
    "dops": Variant("v3", dops_seams, options={**_CR_OPTIONS, "dops_uniform": 0.2, "dops_overlap": 0.5},
                    defaults={"critic_loss": "huber"}, replay_diagnostics=True),
}
#: Experiments whose every Dreamer run records :mod:`.diagnostics` (chapter 5's: its notebook compares the
#: uniform baseline's replay with Curious Replay's and DOPS').
REPLAY_DIAGNOSTICS_STUDIES = frozenset({"dops"})


def records_replay(spec) -> bool:
    """Whether ``spec``'s run records the replay's diagnostics (:mod:`.diagnostics`)."""
    return variant(spec.agent).replay_diagnostics or spec.experiment in REPLAY_DIAGNOSTICS_STUDIES


def _cbwm_variants() -> dict[str, Variant]:
    """Chapter 7's BWM, BWM+O and CBWM (otta_lib.agents.cbwm): DreamerV3 with the CEM bottleneck."""
    from otta_lib.agents.cbwm import seams as cbwm

    return {name: Variant("v3", functools.partial(cbwm.seams, variant=name), options=dict(cbwm.OPTIONS),
                          wrappers=cbwm.env_wrappers) for name in ("bwm", "bwm-o", "cbwm")}


VARIANTS.update(_cbwm_variants())


def variant(agent: str) -> Variant:
    if agent not in VARIANTS:
        raise ValueError(f"unknown Dreamer variant {agent!r}; allowed: {sorted(VARIANTS)}")
    return VARIANTS[agent]


@dataclass(frozen=True)
class DreamerAgentConfig:
    """Dreamer's hyper-parameters, the observation it learns from and the variant's own options."""

    dreamer: DreamerConfig
    observation: str
    options: dict = field(default_factory=dict)


def make_config(spec) -> DreamerAgentConfig:
    kwargs = dict(spec.agent_kwargs)
    own = variant(spec.agent)
    allowed = sorted((*_OWN, *own.options, *(f.name for f in fields(DreamerConfig) if f.name != "version")))
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise ValueError(f"unknown {spec.agent} hyper-parameters {unknown}; allowed: {allowed}")
    options = {name: kwargs.pop(name, default) for name, default in own.options.items()}
    kwargs = {**own.defaults, **kwargs}
    preset = kwargs.pop("preset", spec.scale)
    observation = kwargs.pop("observation", "vector")
    if observation not in OBSERVATIONS:
        raise ValueError(f"unknown Dreamer observation {observation!r}; allowed: {list(OBSERVATIONS)}")
    if observation == "pixels" and spec.is_control:
        raise ValueError(f"{spec.novelty} is a dm_control task: Dreamer learns from its state here "
                         f"(observation='vector'), not pixels")
    if isinstance(kwargs.get("size"), dict):
        kwargs["size"] = ModelSize(**kwargs["size"])
    if own.version == "v2":
        domain = kwargs.pop("domain", "dmc" if spec.is_control else "atari")
        return DreamerAgentConfig(DreamerConfig.v2(preset, domain, **kwargs), observation, options)
    if "domain" in kwargs:
        raise ValueError(f"domain picks a column of DreamerV2's hyper-parameter table; {spec.agent} has one setting")
    return DreamerAgentConfig(DreamerConfig.v3(preset, **kwargs), observation, options)


def check(spec) -> None:
    """Dreamer runs on every NovGrid (discrete actions) and dm_control (continuous) task."""


def _wrappers(spec, config: DreamerAgentConfig) -> tuple:
    extra = variant(spec.agent).wrappers(spec, dict(config.options))
    if config.observation == "vector":
        return envs.observation_wrappers(spec) + extra
    from minigrid.wrappers import ImgObsWrapper, RGBImgPartialObsWrapper

    return (lambda env: RGBImgPartialObsWrapper(env, tile_size=PIXEL_TILE), ImgObsWrapper) + extra


class RunDreamer:
    """A :class:`~.agent.DreamerAgent` for the runner: resumable from a checkpoint, and it closes its env."""

    resumable = True

    def __init__(self, agent):
        self.agent = agent

    @property
    def venv(self):
        return self.agent.venv  # a resumed agent trains in the env restored from its checkpoint

    def learn(self, total_steps: int, recorder, checkpoint=None) -> None:
        if checkpoint is None:
            self.agent.learn(total_steps, recorder)
        else:
            self.agent.learn(total_steps, recorder, checkpoint_path=checkpoint.path, checkpoint_every=checkpoint.every)

    def act(self, observation, state, deterministic: bool):
        return self.agent.act(observation, state, deterministic)

    def acting(self, mode: str):
        return self.agent.acting(mode)

    def updates(self) -> dict[str, int]:
        return self.agent.updates()

    def close(self) -> None:
        self.agent.close()
        self.venv.close()

    def finish(self, table):
        """The table with the agent's diagnostics (:attr:`~.agent.DreamerAgent.diagnostic_names`) as columns:
        each row gets the latest window that ended at or before its env step (NaN before the first); with a
        replay record, ``table.attrs["replay_visits_by_age"]`` (to the manifest) as well."""
        agent = self.agent
        out = with_diagnostics(table, agent.diagnostics, agent.diagnostic_names)
        if agent.replay_record is not None:
            out.attrs["replay_visits_by_age"] = agent.replay_record.visits_by_age(agent.env_steps)
        return out


def with_diagnostics(table, diagnostics: list[dict], names=None):
    """``table`` with a column per diagnostic in ``names`` (default :data:`~.agent.DIAGNOSTICS`), each row the
    value of the latest of ``diagnostics``' windows whose env step is at or before its own (NaN before any)."""
    from otta_lib.agents.dreamer.agent import DIAGNOSTICS

    steps = np.array([row["env_step"] for row in diagnostics], dtype=np.int64)
    latest = np.searchsorted(steps, table["env_step"].to_numpy(), side="right") - 1
    columns = {}
    for name in DIAGNOSTICS if names is None else names:
        # .get: a checkpoint written before a diagnostic was added resumes with NaN for it in its early windows
        values = np.array([row.get(name, np.nan) for row in diagnostics] + [np.nan], dtype=np.float64)
        columns[name] = values[np.where(latest >= 0, latest, len(diagnostics))]
    return table.assign(**columns)


def build(spec, config: DreamerAgentConfig):
    from otta_lib.agents.dreamer.agent import DreamerAgent

    venv = envs.make_train_venv(spec, _wrappers(spec, config))
    seams = variant(spec.agent).seams(spec, config.dreamer, dict(config.options))
    return RunDreamer(DreamerAgent(venv, config.dreamer, spec.seed, replay_diagnostics=records_replay(spec), **seams))


def make_eval_env(spec, config: DreamerAgentConfig):
    return envs.make_eval_env(spec, _wrappers(spec, config))
