"""What one run is: a :class:`RunSpec`, validated on construction, with a stable id and hash."""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass, field

from otta_lib.agents import BASELINE, agent_names, get_family
from otta_lib.control import registry as control_registry
from otta_lib.control.novelties import NOVELTIES as CONTROL_NOVELTIES
from otta_lib.experiments.storage import SCALES, hash_spec
from otta_lib.novgrid import get_novelty, make_novgrid_env
from otta_lib.novgrid.catalogue import NOVELTIES as NOVGRID_NOVELTIES
from otta_lib.novgrid.registration import NovGridSpec

AGENTS = tuple(agent_names())  # every family's agents (otta_lib.agents.FAMILIES)
MAX_SEED = 2**32 - 1


def _positive_int(name, value, minimum=1):
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"RunSpec.{name} must be an int >= {minimum}, got {value!r}")


@dataclass(frozen=True)
class RunSpec:
    """One training run through a novelty.

    ``novelty`` is a NovGrid novelty (with a base ``env`` and grid ``size``) or a NovControl (dm_control) novelty
    such as ``"WalkerThighIncrease"`` (no env or size: ``size`` must be ``None``).

    The agent trains ``pre_steps`` env steps on the source task; the novelty is injected at global step
    ``pre_steps`` (taking effect at each sub-env's next reset) and training goes on for ``post_steps`` more.
    Every ``eval_every`` steps, and once right at the injection (before any post-novelty update, which is what
    resilience and one-shot performance need), the current policy plays ``eval_episodes`` deterministic and as
    many stochastic episodes in an env of the current phase, without learning.
    """

    experiment: str
    novelty: str
    size: int | None
    pre_steps: int
    post_steps: int
    seed: int = 0
    scale: str = "small"
    env: str | None = None
    agent: str = BASELINE
    agent_kwargs: dict = field(default_factory=dict)
    n_envs: int = 1
    eval_every: int = 0
    eval_episodes: int = 5
    max_episode_steps: int | None = None

    def __post_init__(self):
        """Check the whole spec, so that nothing is written for a spec that cannot run."""
        if not isinstance(self.experiment, str) or not self.experiment:
            raise ValueError(f"RunSpec.experiment must be a non-empty name, got {self.experiment!r}")
        if self.scale not in SCALES:
            raise ValueError(f"unknown scale {self.scale!r}; allowed: {list(SCALES)}")
        _positive_int("pre_steps", self.pre_steps)
        _positive_int("post_steps", self.post_steps)
        _positive_int("seed", self.seed, minimum=0)
        if self.seed > MAX_SEED:  # numpy's and SB3's global seeding takes 32-bit seeds
            raise ValueError(f"RunSpec.seed must be <= {MAX_SEED} (2**32 - 1), got {self.seed!r}")
        _positive_int("n_envs", self.n_envs)
        _positive_int("eval_every", self.eval_every, minimum=0)
        _positive_int("eval_episodes", self.eval_episodes, minimum=0)
        if self.max_episode_steps is not None:
            _positive_int("max_episode_steps", self.max_episode_steps)
        if self.is_control:
            if self.size is not None or self.env is not None:
                raise ValueError(f"{self.novelty} is a dm_control novelty: size and env must be None, got "
                                 f"size={self.size!r}, env={self.env!r}")
            if self.max_episode_steps is not None:
                raise ValueError(f"{self.novelty}: dm_control episodes have a fixed time limit; max_episode_steps "
                                 f"must be None, got {self.max_episode_steps!r}")
        else:
            try:
                novelty = get_novelty(self.novelty)
            except ValueError:
                raise ValueError(f"{self.novelty!r} is neither a NovGrid nor a NovControl novelty; allowed: "
                                 f"{sorted(NOVGRID_NOVELTIES)} or {list(CONTROL_NOVELTIES)}") from None
            object.__setattr__(self, "env", self.env or novelty.default_env)
            _check_novgrid_task(self.novelty, self.env, self.size, self.pre_steps, self.max_episode_steps)
        if self.agent not in AGENTS:
            raise ValueError(f"unknown agent {self.agent!r}; allowed: {list(AGENTS)}")
        get_family(self.agent).check(self)  # can the agent run this task at all
        self.agent_config()  # validates the hyper-parameters

    @property
    def is_control(self) -> bool:
        """Whether the novelty is a dm_control one (continuous actions, state observations)."""
        return self.novelty in CONTROL_NOVELTIES

    def agent_config(self):
        """The agent family's config, validated from ``agent_kwargs`` (unknown keys are an error naming the allowed
        ones): e.g. PPO's hyper-parameters and an exploration method's settings, or Dreamer's config."""
        return get_family(self.agent).make_config(self)

    @property
    def env_id(self) -> str:
        if self.is_control:
            return control_registry.env_id(self.novelty)
        return NovGridSpec(self.novelty, self.env, self.size).id

    @property
    def total_steps(self) -> int:
        return self.pre_steps + self.post_steps

    @property
    def run_id(self) -> str:
        if self.is_control:
            return f"{self.novelty}-{self.agent}-seed{self.seed}"
        return f"{self.novelty}-{self.env}-{self.size}x{self.size}-{self.agent}-seed{self.seed}"

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def spec_hash(self) -> str:
        """Changes whenever anything that could change the result changes (used to skip finished runs)."""
        return hash_spec(self.as_dict())

    @classmethod
    def from_dict(cls, values: dict) -> "RunSpec":
        return cls(**values)


@functools.lru_cache(maxsize=1024)
def _check_novgrid_task(novelty: str, env: str, size: int | None, injection_step: int,
                        max_steps: int | None) -> None:
    """Build the env once: checks the base env's name and size and that the novelty applies to it in every phase
    (NovGrid's own check), e.g. LavaProof needs lava, DoorKeyChange a locked door; raises if not.

    Cached, because a sweep repeats the same few tasks over every agent and seed, and each build takes about
    5 ms (a chapter-4 sweep of 280 specs spent 1.3 of its 1.4 s here). A failing check raises and is not cached.
    """
    make_novgrid_env(novelty, env, size, injection_step=injection_step,
                     **({} if max_steps is None else {"max_steps": max_steps}))

