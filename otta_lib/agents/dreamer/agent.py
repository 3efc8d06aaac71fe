"""DreamerV3 (Hafner et al. 2023) in PyTorch; DreamerV2 (Hafner et al. 2021) as a configuration of it.

Read top to bottom: the networks of the world model and the behaviour model, then :class:`DreamerAgent` whose
``learn`` interleaves acting, replay writes and gradient steps at the configured train ratio, and whose
``_update`` is one world-model step (thesis eq. "dreamer:wm_loss", V3 eq. 5) followed by one actor-critic step
in imagination (thesis eqs. "dreamer:tdlambda", "dreamer:critic_loss", "dreamer:actor_loss"; V3 eqs. 6-11).

The three seams (replay selector, latent bottleneck, behaviour split) are constructor arguments; see
:mod:`.replay`, :mod:`.bottleneck` and :mod:`.behaviour` for their contracts.
"""

from __future__ import annotations

import contextlib
import copy
import os
import random
from pathlib import Path
from typing import Callable

import cloudpickle
import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from otta_lib.agents.dreamer.behaviour import BehaviourSplit, ImaginedBatch
from otta_lib.agents.dreamer.bottleneck import ACT, IMAGINE, Bottleneck, BottleneckContext, IdentityBottleneck
from otta_lib.agents.dreamer.config import DreamerConfig, check_spaces, image_stages
from otta_lib.agents.dreamer.diagnostics import REPLAY_DIAGNOSTICS, ReplayRecord
from otta_lib.agents.dreamer.maths import (ReturnNormalizer, TwoHot, kl_loss, lambda_returns, sample_onehot, symexp,
                                           symlog, unimix_logprobs)
from otta_lib.agents.dreamer.networks import (ConvDecoder, ConvEncoder, OneHotFeat, VectorDecoder, VectorEncoder, mlp,
                                              onehot_index, run_mlp)
from otta_lib.agents.dreamer.replay import SequenceReplay, Selector, UniformSelector
from otta_lib.agents.dreamer.rssm import RSSM


class ScalarHead(nn.Module):
    """A scalar predictor: two-hot over symlog bins (V3, reward and critic) or a Normal mean with unit variance
    (V2, whose negative log-likelihood is half the squared error). V3 zero-initialises the output layer."""

    def __init__(self, inp: int, config: DreamerConfig, twohot: TwoHot):
        super().__init__()
        self.twohot = twohot if config.head == "twohot" else None
        out = twohot.n if self.twohot is not None else 1
        self.net = mlp(inp, config.size.units, config.size.layers, config, out=out, zero_out=config.zero_init_heads)

    def mean(self, x) -> torch.Tensor:
        return self.mean_of(run_mlp(self.net, x))

    def nll_and_mean(self, x, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The NLL and (detached) the prediction, from one forward pass."""
        out = run_mlp(self.net, x)
        return self.nll_of(out, target), self.mean_of(out.detach())

    def mean_of(self, out: torch.Tensor) -> torch.Tensor:
        return self.twohot.mean(out) if self.twohot is not None else out.squeeze(-1)

    def nll_of(self, out: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        if self.twohot is not None:
            return self.twohot.nll(out, target)
        return 0.5 * (out.squeeze(-1) - target.detach()) ** 2


class WorldModel(nn.Module):
    """Encoder, RSSM, bottleneck, and the decoder / reward / continue heads (thesis eq. "World Model")."""

    def __init__(self, obs_space: gym.spaces.Box, kind: str, action_dim: int, config: DreamerConfig,
                 bottleneck: Callable[[int], Bottleneck] | None, twohot: TwoHot):
        super().__init__()
        self.kind, self.config = kind, config
        if kind == "pixels":
            stages = image_stages(obs_space.shape, config.cnn_stages)
            self.encoder = ConvEncoder(obs_space.shape, stages, config)
        else:
            self.encoder = VectorEncoder(obs_space.shape[0], config)
        self.rssm = RSSM(self.encoder.out_dim, action_dim, config)
        self.bottleneck = (bottleneck or IdentityBottleneck)(self.rssm.feat_dim)
        latent = self.bottleneck.out_dim
        if kind == "pixels":
            self.decoder = ConvDecoder(latent, obs_space.shape, stages, config)
        else:
            self.decoder = VectorDecoder(latent, obs_space.shape[0], config)
        self.reward = ScalarHead(latent, config, twohot)
        self.cont = mlp(latent, config.size.units, config.size.layers, config, out=1)

    def latent(self, h, z, context: BottleneckContext):
        return self.bottleneck(torch.cat([h, z], -1), context)

    def decoder_loss(self, latent: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Per-step observation loss: squared error summed over the observation (V3: on symlog targets for
        vectors and on [-0.5, 0.5] pixels; V2: Normal NLL = half the squared error)."""
        pred = self.decoder(latent)
        if self.kind == "pixels":
            sq = (pred - (obs.float() / 255.0 - 0.5)) ** 2
            sq = sq.sum((-3, -2, -1))
        else:
            target = symlog(obs) if self.config.symlog_inputs else obs
            sq = ((pred - target) ** 2).sum(-1)
        return sq if self.config.version == "v3" else 0.5 * sq


class Actor(nn.Module):
    """π(a | s): a categorical with unimix over Discrete actions, or a Normal with tanh mean and std in
    [min, max] over [-1, 1] actions (samples clipped with straight-through gradients)."""

    def __init__(self, inp: int, action_dim: int, discrete: bool, config: DreamerConfig):
        super().__init__()
        self.discrete, self.config = discrete, config
        self.net = mlp(inp, config.size.units, config.size.layers, config,
                       out=action_dim if discrete else 2 * action_dim)

    def _params(self, latent):
        out = run_mlp(self.net, latent)
        if self.discrete:
            return unimix_logprobs(out, self.config.unimix), None
        mean, std = out.chunk(2, -1)
        lo, hi = self.config.action_min_std, self.config.action_max_std
        return torch.tanh(mean), (hi - lo) * torch.sigmoid(std + 2.0) + lo

    def sample(self, latent, generator, deterministic: bool = False) -> torch.Tensor:
        return self._draw(*self._params(latent), generator, deterministic)

    def sample_entropy(self, latent, generator) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`sample` with its gradients, for dynamics backprop, and the entropy, from one forward pass.
        A discrete sample is one-hot with straight-through gradients (V2 §2.1): without them the actor would get
        no gradient at all."""
        a, std = self._params(latent)
        if self.discrete:
            return sample_onehot(a, generator, straight_through=True), self._entropy(a, std)
        return self._draw(a, std, generator, False), self._entropy(a, std)

    def _entropy(self, a, std) -> torch.Tensor:
        """H[π] from :meth:`_params`'s outputs (log-probabilities, or the Normal's mean and std)."""
        if self.discrete:
            return -(a.exp() * a).sum(-1)
        return torch.distributions.Normal(a, std).entropy().sum(-1)

    def _draw(self, a, std, generator, deterministic: bool) -> torch.Tensor:
        if self.discrete:
            if deterministic:
                return F.one_hot(a.argmax(-1), a.shape[-1]).float()
            return sample_onehot(a, generator, straight_through=False)
        if deterministic:
            return a
        raw = a + std * torch.randn(a.shape, generator=generator)
        return raw + (raw.clamp(-1.0, 1.0) - raw).detach()

    def sample_logp_entropy(self, latent, generator):
        """A sample (no gradient) with its log-probability and the entropy (with gradients to the actor)."""
        logp, std = self._params(latent)
        if self.discrete:
            action = sample_onehot(logp.detach(), generator, straight_through=False)
            return action, (logp * action).sum(-1), self._entropy(logp, std)
        action = (logp + std * torch.randn(logp.shape, generator=generator)).detach().clamp(-1.0, 1.0)
        return action, torch.distributions.Normal(logp, std).log_prob(action).sum(-1), self._entropy(logp, std)

    def logp_entropy(self, latent, actions):
        a, std = self._params(latent)
        if self.discrete:
            return (a * actions).sum(-1), self._entropy(a, std)
        return torch.distributions.Normal(a, std).log_prob(actions.detach()).sum(-1), self._entropy(a, std)


#: What :attr:`DreamerAgent.diagnostics` averages per window of updates (each also in ``last_metrics``):
#: ``critic_value``, the critic's mean value of the imagination's start states (the one its λ-returns
#: bootstrap from: V2's target critic); ``policy_entropy``, the actor's mean entropy over imagination (nats);
#: ``reward_bias_at_zero``, the reward head's mean prediction on replayed steps whose reward is exactly 0 (NaN in
#: a window without one) -- a bias b there is worth b / (1 - γ) to an episode that never ends; ``wm_loss``;
#: ``critic_value_max``, the largest value the critic gave any imagined state, the window's maximum, not its mean:
#: a critic over-valuing only the states the actor loops in hides in the mean over replayed starts (a DreamerV2
#: LavaProof run that collapsed had a mean of 0.5-0.8 while it valued its looping states at 0.84 and imagined
#: values reached 3.8, above any return the task pays).
DIAGNOSTICS = ("critic_value", "policy_entropy", "reward_bias_at_zero", "wm_loss", "critic_value_max")
_WINDOW_REDUCE = {"critic_value_max": np.max}  # every other diagnostic is the window's mean


def _flag_grads(module: nn.Module, flag: bool) -> None:
    for p in module.parameters():
        p.requires_grad_(flag)


class DreamerAgent:
    """The agent contract the runner calls: ``learn``, ``act``, ``acting``, ``updates``, ``close``.

    ``selector`` (replay seam), ``bottleneck`` (a factory ``feat_dim -> Bottleneck``) and ``behaviour_split``
    default to DreamerV3's uniform replay, identity and "everything to both". ``info_fields`` names per-step
    values of the env's ``info`` to keep in the replay (``{"concepts": ((k,), np.float32)}``): every step's and
    every reset's info must hold each of them, and the bottleneck sees them in training.

    ``diagnostics`` gains one row per ``diagnostics_every`` updates: the env step and the means over those
    updates of :data:`DIAGNOSTICS` -- what the agent believed while it trained, so that a run that stops
    learning can be read afterwards (a DreamerV2 run that collapsed to time-outs had a critic valuing a
    never-ending episode above the goal's 0.97, fed by a reward head predicting about +0.007 where the reward
    is 0; data/pilots/dreamer-v2-collapse).

    With ``replay_diagnostics`` the agent also keeps a :class:`~.diagnostics.ReplayRecord` (``replay_record``):
    its windows gain :data:`~.diagnostics.REPLAY_DIAGNOSTICS` (the post-novelty share of the world-model
    batches, the actor's and the critic's TD errors and their overlap) and the record holds every replayed
    step's visits, for :meth:`~.diagnostics.ReplayRecord.visits_by_age`. It is off by default so that a plain
    run's diagnostics and checkpoint are as they were; it changes nothing that is trained (no random draw, no
    value the losses see).
    """

    def __init__(self, venv, config: DreamerConfig, seed: int, *, selector: Selector | None = None,
                 bottleneck: Callable[[int], Bottleneck] | None = None,
                 behaviour_split: Callable[[ImaginedBatch], tuple[ImaginedBatch, ImaginedBatch]] | None = None,
                 diagnostics_every: int = 50, info_fields: dict[str, tuple] | None = None,
                 replay_diagnostics: bool = False):
        if isinstance(diagnostics_every, bool) or not isinstance(diagnostics_every, int) or diagnostics_every < 1:
            raise ValueError(f"diagnostics_every must be a positive int (updates), got {diagnostics_every!r}")
        if not isinstance(config, DreamerConfig):
            raise TypeError(f"config must be a DreamerConfig, got {type(config).__name__}")
        self.config, self.seed, self.venv = config, int(seed), venv
        self.kind = check_spaces(venv.observation_space, venv.action_space, config)
        self.discrete = isinstance(venv.action_space, gym.spaces.Discrete)
        self.action_dim = int(venv.action_space.n) if self.discrete else int(venv.action_space.shape[0])
        self.num_envs = venv.num_envs
        self.obs_shape = venv.observation_space.shape
        obs_dtype = venv.observation_space.dtype
        store_dtype = obs_dtype if np.issubdtype(obs_dtype, np.integer) and obs_dtype.itemsize == 1 else np.float32
        self.twohot = TwoHot(config.bins)
        # Networks are initialised from a seed-derived stream without disturbing the caller's global RNG.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.wm = WorldModel(venv.observation_space, self.kind, self.action_dim, config, bottleneck, self.twohot)
            latent = self.wm.bottleneck.out_dim
            self.actor = Actor(latent, self.action_dim, self.discrete, config)
            self.critic = ScalarHead(latent, config, self.twohot)
        self.slow_critic = copy.deepcopy(self.critic)
        _flag_grads(self.slow_critic, False)
        adam = torch.optim.AdamW if config.weight_decay > 0 else torch.optim.Adam
        extra = {"weight_decay": config.weight_decay} if config.weight_decay > 0 else {}
        extra["foreach"] = True
        self.wm_opt = adam(self.wm.parameters(), lr=config.wm_lr, eps=config.wm_eps, **extra)
        self.actor_opt = adam(self.actor.parameters(), lr=config.actor_lr, eps=config.ac_eps, **extra)
        self.critic_opt = adam(self.critic.parameters(), lr=config.critic_lr, eps=config.ac_eps, **extra)
        self.retnorm = ReturnNormalizer(config.retnorm_decay, config.retnorm_limit, config.retnorm_low,
                                        config.retnorm_high)
        self.info_fields = dict(info_fields or {})
        self.replay = SequenceReplay(config.capacity, self.num_envs, self.obs_shape, store_dtype, self.action_dim,
                                     config.seq_len, selector if selector is not None else
                                     UniformSelector(config.seq_len), extra_fields=self.info_fields)
        self._interventions: dict[int, float] = {}
        self.split = behaviour_split or BehaviourSplit()
        self.gen = torch.Generator().manual_seed(self.seed)               # training: latents, actions
        self.act_gen = torch.Generator().manual_seed(self.seed + 7919)     # act(): evaluations elsewhere
        self.rng = np.random.default_rng(self.seed)                        # replay sampling, prefill actions
        self.py_random = random.Random(self.seed)
        self.mode = "stochastic"
        self.env_steps = self.wm_updates = self.policy_updates = 0
        self._credit = 0.0
        self._obs = None
        self._last_ckpt = 0
        self.last_metrics: dict[str, float] = {}
        self.diagnostics_every = diagnostics_every
        self.diagnostics: list[dict] = []
        self.replay_record = ReplayRecord(len(self.replay.reward)) if replay_diagnostics else None
        #: the names of each :attr:`diagnostics` row's values (besides its env step and update count)
        self.diagnostic_names = DIAGNOSTICS + (REPLAY_DIAGNOSTICS if replay_diagnostics else ())
        self._window: dict[str, list[float]] = {name: [] for name in self.diagnostic_names}

    # -- acting ---------------------------------------------------------------------------------------------
    def _obs_tensor(self, obs: np.ndarray) -> torch.Tensor:
        if self.kind == "pixels":
            return torch.from_numpy(np.ascontiguousarray(obs))
        return torch.from_numpy(np.asarray(obs, dtype=np.float32))

    def _env_action(self, action: torch.Tensor) -> np.ndarray:
        if self.discrete:
            return action.argmax(-1).numpy()
        return np.clip(action.numpy(), -1.0, 1.0).astype(np.float32)

    def _begin(self) -> None:
        self.venv.seed(self.seed)
        obs = self.venv.reset()
        self._obs = obs
        with torch.no_grad():
            self._h, self._z = self.wm.rssm.initial(self.num_envs)
        self._prev = torch.zeros(self.num_envs, self.action_dim)
        self._first = np.ones(self.num_envs, dtype=bool)
        envs, infos = np.arange(self.num_envs), self._reset_infos()
        rows = self.replay.add(envs, obs, np.zeros((self.num_envs, self.action_dim)), np.zeros(self.num_envs),
                               np.ones(self.num_envs, bool), np.zeros(self.num_envs, bool),
                               self._info_values(infos, envs))
        self._note_writes(rows, infos, envs)

    def _reset_infos(self) -> list[dict]:
        """The infos of each sub-env's latest reset (SB3 keeps them beside the auto-reset observation)."""
        return getattr(self.venv, "reset_infos", None) or [{} for _ in range(self.num_envs)]

    def _info_values(self, infos, envs) -> dict[str, np.ndarray] | None:
        """Each info field's values for sub-envs ``envs``, from their ``infos``; a missing one is an error."""
        if not self.info_fields:
            return None
        values = {}
        for name in self.info_fields:
            missing = [int(i) for i in envs if name not in infos[i]]
            if missing:
                raise ValueError(f"info field {name!r} is not in the env's info of sub-env {missing[0]} (its keys: "
                                 f"{sorted(infos[missing[0]])}); the agent was asked to store {sorted(self.info_fields)}")
            values[name] = np.stack([np.asarray(infos[i][name]) for i in envs])
        return values

    @torch.no_grad()
    def _policy(self) -> torch.Tensor:
        embed = self.wm.encoder(self._obs_tensor(self._obs))
        self._h, self._z, _ = self.wm.rssm.obs_step(self._h, self._z, self._prev, embed,
                                                    torch.from_numpy(self._first), self.gen)
        if self.env_steps < self.config.prefill:
            if self.discrete:
                return F.one_hot(torch.from_numpy(self.rng.integers(0, self.action_dim, self.num_envs)),
                                 self.action_dim).float()
            return torch.from_numpy(self.rng.uniform(-1, 1, (self.num_envs, self.action_dim)).astype(np.float32))
        latent, _ = self.wm.latent(self._h, self._z, ACT)
        return self.actor.sample(latent, self.gen)

    def _store(self, action: torch.Tensor, obs, rewards, dones, infos) -> None:
        dones = np.asarray(dones, dtype=bool)
        rows = obs.copy() if dones.any() else obs
        terminal = np.zeros(self.num_envs, dtype=bool)
        for i in np.flatnonzero(dones):
            rows[i] = infos[i]["terminal_observation"]
            terminal[i] = not infos[i].get("TimeLimit.truncated", False)
        envs = np.arange(self.num_envs)
        written = self.replay.add(envs, rows, action.numpy(), rewards, np.zeros(self.num_envs, bool), terminal,
                                  self._info_values(infos, envs))
        self._note_writes(written, infos, envs)      # a terminal row is of the episode it ends
        if dones.any():
            done, reset_infos = np.flatnonzero(dones), self._reset_infos()
            written = self.replay.add(done, obs[done], np.zeros((len(done), self.action_dim)), np.zeros(len(done)),
                                      np.ones(len(done), bool), np.zeros(len(done), bool),
                                      self._info_values(reset_infos, done))
            self._note_writes(written, reset_infos, done)
        self._obs, self._prev, self._first = obs, action, dones

    def _note_writes(self, rows, infos, envs) -> None:
        """Tell the replay record (if any) which rows sub-envs ``envs`` just wrote, and their episodes' novelty
        phase: ``info["novelty_phase"]`` (NovGrid's and dm_control's; it changes only at a reset), else the
        vector env's current phase (an env without novelties: 0)."""
        if self.replay_record is None:
            return
        current = int(getattr(self.venv, "phase", 0))
        phases = np.array([int(infos[i].get("novelty_phase", current)) for i in envs], dtype=np.int64)
        self.replay_record.on_write(rows, self.env_steps, phases)

    def learn(self, total_steps: int, recorder, checkpoint_path=None, checkpoint_every: int = 0) -> "DreamerAgent":
        """Step the venv until ``total_steps`` env steps (summed over sub-envs), training at the train ratio.

        After every ``venv.step`` the recorder gets ``step(env_step, rewards, dones, infos, phase)``. With
        ``checkpoint_path``, everything needed to continue bit-identically is written atomically every
        ``checkpoint_every`` env steps, and an existing checkpoint is restored first.
        """
        if checkpoint_path is not None and Path(checkpoint_path).exists():
            self._restore(checkpoint_path, recorder)
        elif self._obs is None:
            self._begin()
        ratio = self.config.updates_per_env_step()
        while self.env_steps < total_steps:
            action = self._policy()
            obs, rewards, dones, infos = self.venv.step(self._env_action(action))
            self.env_steps += self.num_envs
            self._store(action, obs, rewards, dones, infos)
            recorder.step(env_step=self.env_steps, rewards=rewards, dones=dones, infos=infos,
                          phase=getattr(self.venv, "phase", 0))
            if self.env_steps >= self.config.prefill and self.replay.can_sample():
                self._credit += self.num_envs * ratio
                while self._credit >= 1.0:
                    self._update()
                    self._credit -= 1.0
            if (checkpoint_path is not None and checkpoint_every > 0
                    and self.env_steps // checkpoint_every > self._last_ckpt // checkpoint_every):
                self._last_ckpt = self.env_steps
                self.save(checkpoint_path, recorder)
        return self

    @torch.no_grad()
    def act(self, observation, state=None, deterministic: bool = False):
        """One unbatched observation → (env action, recurrent state); ``state=None`` at an episode's first step.

        Uses its own RNG stream and state, so the training env's RSSM state and streams are untouched.
        """
        obs = self._obs_tensor(np.asarray(observation)[None])
        if state is None:
            (h, z), prev, first = self.wm.rssm.initial(1), torch.zeros(1, self.action_dim), torch.ones(1)
        else:
            (h, z, prev), first = state, torch.zeros(1)
        h, z, _ = self.wm.rssm.obs_step(h, z, prev, self.wm.encoder(obs), first, self.act_gen)
        latent, _ = self.wm.latent(h, z, self._act_context())
        action = self.actor.sample(latent, self.act_gen, deterministic=deterministic)
        env_action = self._env_action(action)[0]
        return (int(env_action) if self.discrete else env_action), (h, z, action)

    @contextlib.contextmanager
    def acting(self, mode: str):
        if mode not in ("deterministic", "stochastic"):
            raise ValueError(f"acting mode must be 'deterministic' or 'stochastic', got {mode!r}")
        before, self.mode = self.mode, mode
        try:
            yield self
        finally:
            self.mode = before

    def updates(self) -> dict:
        return {"policy_updates": self.policy_updates, "world_model_updates": self.wm_updates}

    # -- interventions (chapter 7) --------------------------------------------------------------------------
    def _act_context(self) -> BottleneckContext:
        return BottleneckContext("act", interventions=dict(self._interventions)) if self._interventions else ACT

    @contextlib.contextmanager
    def intervene(self, interventions: dict[int, float]):
        """Within the block, :meth:`act` and :meth:`decode` see concept ``i``'s probability forced to
        ``interventions[i]`` (0 or 1, or any value in [0, 1]); training is never intervened on."""
        concepts = getattr(self.wm.bottleneck, "concepts", 0)
        if not concepts:
            raise ValueError(f"cannot intervene: the bottleneck {type(self.wm.bottleneck).__name__} has no concepts")
        for index, value in interventions.items():
            if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < concepts:
                raise ValueError(f"concept index {index!r} is not in 0..{concepts - 1}")
            if not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"concept {index}'s forced probability {value!r} is not in [0, 1]")
        before, self._interventions = self._interventions, {int(i): float(v) for i, v in interventions.items()}
        try:
            yield self
        finally:
            self._interventions = before

    @torch.no_grad()
    def decode(self, observation, state=None) -> tuple[np.ndarray, tuple]:
        """The world model's reconstruction of one observation (the decoding of the posterior's mode, under any
        :meth:`intervene` in force) and the recurrent state, as :meth:`act` takes it. Vector observations come
        back in observation units (symexp of the symlog prediction where V3 symlogs), pixels in [0, 255]."""
        obs = self._obs_tensor(np.asarray(observation)[None])
        if state is None:
            (h, z), prev, first = self.wm.rssm.initial(1), torch.zeros(1, self.action_dim), torch.ones(1)
        else:
            (h, z, prev), first = state, torch.zeros(1)
        # the posterior's mode, not a sample: a decoding is reproducible and draws from no RNG stream of the agent
        h, _, logp = self.wm.rssm.obs_step(h, z, prev, self.wm.encoder(obs), first, torch.Generator())
        z = torch.zeros_like(logp).scatter_(-1, logp.argmax(-1, keepdim=True), 1.0).flatten(-2)
        latent, _ = self.wm.latent(h, z, self._act_context())
        pred = self.wm.decoder(latent)[0]
        if self.kind == "pixels":
            image = ((pred + 0.5).clamp(0.0, 1.0) * 255.0).round()
            return image.to(torch.uint8).numpy(), (h, z, prev)
        return (symexp(pred) if self.config.symlog_inputs else pred).numpy(), (h, z, prev)

    def close(self) -> None:
        """Release the training envs and the replay memory."""
        self.venv.close()
        self.replay = None

    # -- learning -------------------------------------------------------------------------------------------
    def _update(self) -> None:
        """One gradient step of the world model, then one of the actor and of the critic, on one replayed batch."""
        starts, batch = self.replay.sample(self.config.batch_size, self.rng)
        if self.replay_record is not None:
            self.replay_record.on_sample(batch["rows"])
        h, z, cont, feedback = self.world_model_step(batch)
        td, split_feedback = self._behaviour_step(h, z, cont, batch.get("source"))
        feedback["td_error"] = td
        for name, value in split_feedback.items():
            if name in feedback:
                raise ValueError(f"the behaviour split's feedback {name!r} is one of the agent's own "
                                 f"({sorted(feedback)}); name it otherwise")
            value = np.asarray(value.detach() if isinstance(value, torch.Tensor) else value)
            if value.shape != (self.config.batch_size * self.config.seq_len,):
                raise ValueError(f"the behaviour split's feedback {name!r} has shape {value.shape}, expected one "
                                 f"value per imagined trajectory, ({self.config.batch_size * self.config.seq_len},)")
            feedback[name] = value.reshape(self.config.batch_size, self.config.seq_len)
        self.replay.selector.update(starts, feedback)
        self._record_diagnostics()

    def _record_diagnostics(self) -> None:
        latest = self.last_metrics if self.replay_record is None else {**self.last_metrics, **self.replay_record.last}
        for name in self.diagnostic_names:
            self._window[name].append(latest[name])
        if self.wm_updates % self.diagnostics_every == 0:
            row = {"env_step": self.env_steps, "world_model_updates": self.wm_updates}
            for name, values in self._window.items():
                finite = [v for v in values if np.isfinite(v)]
                row[name] = float(_WINDOW_REDUCE.get(name, np.mean)(finite)) if finite else float("nan")
                values.clear()
            self.diagnostics.append(row)

    def world_model_step(self, batch: dict):
        """One gradient step of the world model on a replayed ``batch`` (the replay's ``sample`` layout): V3 eq. 5,
        prediction losses + balanced KL with free bits, plus the bottleneck's aux losses; with ``batch["weight"]``
        ((B,) or (B, T)) the mean over steps is weighted by it. Public because the world model is also trained on
        its own, off any env: chapter 7's offline pre-training and the update benchmark call it.

        Returns the posterior states and continue flags (detached, the imagination's start states) and the
        selector's per-step feedback, (B, T) numpy arrays (:data:`~.replay.FEEDBACK`, without ``td_error``).
        """
        c = self.config
        obs = self._obs_tensor(batch["obs"])
        action = torch.from_numpy(batch["action"])
        reward = torch.from_numpy(batch["reward"])
        is_first = torch.from_numpy(batch["is_first"])
        cont = 1.0 - torch.from_numpy(batch["is_terminal"]).float()
        embed = self.wm.encoder(obs)
        h, z, post, prior = self.wm.rssm.observe(embed, action, is_first, self.gen)
        fields = {name: torch.from_numpy(batch[name]) for name in self.info_fields}
        latent, aux = self.wm.latent(h, z, BottleneckContext("train", fields=fields))
        dec = self.wm.decoder_loss(latent, obs)
        rew, reward_pred = self.wm.reward.nll_and_mean(latent, reward)
        con = F.binary_cross_entropy_with_logits(self.wm.cont(latent).squeeze(-1), cont, reduction="none")
        kl, dyn, rep = kl_loss(post, prior, c.kl_dyn, c.kl_rep, c.free_bits, c.free_bits_mode)
        per_step = dec + rew + c.cont_scale * con + kl
        if "weight" in batch:
            weight = torch.from_numpy(batch["weight"])
            wm_loss = (per_step * (weight[:, None] if weight.dim() == 1 else weight)).mean()
        else:
            wm_loss = per_step.mean()
        feedback = {"rows": batch["rows"], "wm_loss": per_step.detach().numpy(), "decoder": dec.detach().numpy(),
                    "reward": rew.detach().numpy(), "continue": (c.cont_scale * con).detach().numpy(),
                    "kl": dyn.detach().numpy()}
        for name, value in aux.items():
            if value.dim() == 0:
                wm_loss = wm_loss + value
            elif tuple(value.shape) == tuple(per_step.shape):
                wm_loss = wm_loss + value.mean()
                feedback[f"aux/{name}"] = value.detach().numpy()
            else:
                raise ValueError(f"the bottleneck's aux loss {name!r} has shape {tuple(value.shape)}; a scalar or "
                                 f"one value per replayed step {tuple(per_step.shape)} is allowed")
        self.wm_opt.zero_grad(set_to_none=True)
        wm_loss.backward()
        nn.utils.clip_grad_norm_(self.wm.parameters(), c.wm_clip)
        self.wm_opt.step()
        self.wm_updates += 1
        self.last_metrics = {"wm_loss": float(wm_loss.detach()), "kl_dyn": float(dyn.detach().mean()),
                             "kl_rep": float(rep.detach().mean()), "decoder": float(dec.detach().mean()),
                             "reward": float(rew.detach().mean())}
        at_zero = reward == 0
        self.last_metrics["reward_bias_at_zero"] = (float(reward_pred[at_zero].mean()) if bool(at_zero.any())
                                                    else float("nan"))
        n = c.batch_size * c.seq_len
        return h.detach().reshape(n, -1), z.detach().reshape(n, -1), cont.reshape(n), feedback

    def offline_update(self, batch: dict) -> None:
        """One full update on a ``batch`` that this agent's replay did not draw (the replay's ``sample`` layout):
        :meth:`world_model_step`, then one actor and one critic step imagining from every posterior state of the
        batch, as a run's update makes them. Chapter 7's offline pre-training calls it: the thesis pre-trains the
        actor-critic in the world model's imagination with the world model. The selector is not told (it drew
        nothing)."""
        h, z, cont, _ = self.world_model_step(batch)
        self._behaviour_step(h, z, cont)

    def _behaviour_step(self, h, z, cont, source=None) -> tuple[np.ndarray, dict]:
        """Imagine from every replayed posterior state, split the batch, one actor and one critic step.
        Returns the mean weighted |λ-error| per start state, (B, T), and the split's own feedback (if any)."""
        c = self.config
        imagined = self._imagine(h, z, cont)
        if source is not None:   # row b's sampler, for each of its T start states
            imagined.source = torch.from_numpy(np.repeat(source, c.seq_len))
        split = self.split(imagined)
        if not isinstance(split, tuple) or len(split) not in (2, 3):
            raise ValueError("a behaviour split returns (actor_batch, critic_batch) or (actor_batch, critic_batch, "
                             f"feedback), got {type(split).__name__}")
        actor_batch, critic_batch = split[:2]
        split_feedback = split[2] if len(split) == 3 else {}
        actor_loss, entropy = self._actor_loss(actor_batch)
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        nn.utils.clip_grad_norm_(self.actor.parameters(), c.ac_clip)
        self.actor_opt.step()
        self.policy_updates += 1

        critic_loss = self._critic_loss(critic_batch)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        nn.utils.clip_grad_norm_(self.critic.parameters(), c.ac_clip)
        self.critic_opt.step()
        self._update_slow_critic()
        self.last_metrics.update(actor_loss=float(actor_loss.detach()), critic_loss=float(critic_loss.detach()),
                                 return_scale=float(self._scale), policy_entropy=entropy,
                                 critic_value=float(imagined.values[0].mean()),
                                 critic_value_max=float(imagined.values.max()))
        with torch.no_grad():
            td = (imagined.weights * (imagined.returns - imagined.values[:-1]).abs()).mean(0)
        if self.replay_record is not None:   # the same δ a DOPS split sorts by (dops.trajectory_td_error)
            self.replay_record.on_split(td.numpy(), actor_batch.start_index.numpy(),
                                        critic_batch.start_index.numpy())
        return td.reshape(c.batch_size, c.seq_len).numpy(), split_feedback

    def _imagine(self, h, z, cont0) -> ImaginedBatch:
        """Roll the prior forward H steps with the actor; λ-returns, weights and advantages (V3 eqs. 6-11).

        Discrete actions (REINFORCE) need no gradient through the rollout, so it runs under no_grad; for
        dynamics backprop the graph runs from the actor's actions through the frozen world model to the returns.
        """
        c = self.config
        backprop = (c.actor_grad_continuous if not self.discrete else c.actor_grad_discrete) == "dynamics"
        # With the identity bottleneck every consumer's input is cat(h, z) with z one-hot, and the states are
        # handed around as OneHotFeat so that the first layers sum z's weight columns (networks.run_mlp).
        sparse = type(self.wm.bottleneck) is IdentityBottleneck
        classes = self.wm.rssm.classes
        _flag_grads(self.wm, False)
        _flag_grads(self.critic, False)
        logps, entropies, actions, hs, zs, indices, latents = [], [], [], [h], [z], [], []
        try:
            with torch.set_grad_enabled(backprop):
                index = onehot_index(z, classes) if sparse else None
                indices.append(index)
                if not sparse:
                    latents.append(self.wm.latent(h, z, IMAGINE)[0])
                for _ in range(c.horizon):
                    if sparse:
                        state = OneHotFeat(h.detach(), z.detach(), index)
                    else:
                        state = latents[-1].detach()
                    if backprop:
                        # The entropy comes from the same actor pass as the action, not a second one over the
                        # whole (dense) trajectory in the actor's loss.
                        a, entropy = self.actor.sample_entropy(state, self.gen)
                        entropies.append(entropy)
                    else:
                        # REINFORCE: the actor's outputs on the rollout are kept (with their graph) for its loss,
                        # instead of a second forward pass over the whole trajectory.
                        with torch.enable_grad():
                            a, logp, entropy = self.actor.sample_logp_entropy(state, self.gen)
                        logps.append(logp)
                        entropies.append(entropy)
                    if sparse:
                        h, z, index = self.wm.rssm.img_step_indexed(h, z, index, a, self.gen)
                    else:
                        h, z = self.wm.rssm.img_step(h, z, a, self.gen)
                        latents.append(self.wm.latent(h, z, IMAGINE)[0])
                    hs.append(h)
                    zs.append(z)
                    indices.append(index)
                    actions.append(a)
                actions = torch.stack(actions)
                # s_1..s_H are stacked on their own and the reward / continue heads run on them directly: had they
                # run on a slice [1:] of the whole trajectory, backward would allocate (and page in) a zero-filled
                # gradient of the full (H+1, N, F) stack per slice; cat's backward only takes views.
                if sparse and not backprop:
                    # No graph: h and z are written straight into the (H+1, N, F) states, the heads read views.
                    feats = hs[0].new_empty((c.horizon + 1, hs[0].shape[0], hs[0].shape[1] + zs[0].shape[1]))
                    deter = hs[0].shape[1]
                    for t, (hh, zz) in enumerate(zip(hs, zs)):
                        feats[t, :, :deter], feats[t, :, deter:] = hh, zz
                    every = OneHotFeat(feats[..., :deter], feats[..., deter:], torch.stack(indices))
                    nexts = OneHotFeat(every.h[1:], every.z[1:], every.index[1:])
                    firsts = OneHotFeat(every.h[:-1], every.z[:-1], every.index[:-1])
                elif sparse:
                    h_next, z_next, i_next = torch.stack(hs[1:]), torch.stack(zs[1:]), torch.stack(indices[1:])
                    nexts = OneHotFeat(h_next, z_next, i_next)
                    every = OneHotFeat(torch.cat([hs[0][None], h_next]), torch.cat([zs[0][None], z_next]),
                                       torch.cat([indices[0][None], i_next]))
                    feats = every.dense
                    firsts = OneHotFeat(every.h[:-1].detach(), every.z[:-1].detach(), every.index[:-1])
                else:
                    nexts = torch.stack(latents[1:])
                    every = feats = torch.cat([latents[0][None], nexts])
                    firsts = feats[:-1].detach()
                rewards = self.wm.reward.mean(nexts)
                cont_logit = run_mlp(self.wm.cont, nexts).squeeze(-1)
                # V3's reference code discounts by the continue head's mode, V2's by its probability.
                cont = (cont_logit > 0).float() if c.imagine_continue == "mode" else torch.sigmoid(cont_logit)
                critic_out = slow_values = None
                if backprop:
                    # The values carry the graph to the states (the critic is frozen here); the critic loss makes
                    # its own pass on the detached states. (Sharing one pass would need the actor's backward to
                    # keep the whole imagination graph alive for the critic's: ~+300 MiB at size XS.)
                    values = (self.slow_critic if c.returns_from_slow else self.critic).mean(every)
                    _flag_grads(self.critic, True)
                    critic_out = run_mlp(self.critic.net, firsts)
                else:
                    # One critic pass serves both the λ-return bootstrap and the critic loss.
                    _flag_grads(self.critic, True)
                    with torch.enable_grad():       # (slicing too: a view made under no_grad drops the graph)
                        out = run_mlp(self.critic.net, every)
                        critic_out = out[:-1]
                    values = self.slow_critic.mean(every) if c.returns_from_slow else self.critic.mean_of(out.detach())
                if c.slow_critic_reg > 0:
                    with torch.no_grad():           # the slow critic's regularisation target (V3)
                        slow_values = self.slow_critic.mean(firsts)
                discounts = c.gamma * cont
                returns = lambda_returns(rewards, values, discounts, c.lam)
        finally:
            _flag_grads(self.wm, True)
            _flag_grads(self.critic, True)
        continues = torch.cat([cont0[None], cont.detach()], 0)
        with torch.no_grad():
            weights = torch.cumprod(torch.cat([cont0[None], discounts[:-1].detach()], 0), 0)
            if c.return_norm == "percentile":
                self.retnorm.update(returns)
                scale = self.retnorm.scale()
            else:
                scale = torch.tensor(1.0)
            advantages = (returns.detach() - values[:-1].detach()) / scale
        self._scale = scale
        return ImaginedBatch(feats=feats, actions=actions.detach(), rewards=rewards.detach(), continues=continues,
                             values=values.detach(), returns=returns, advantages=advantages, weights=weights,
                             start_index=torch.arange(h.shape[0]),
                             policy_logp=torch.stack(logps) if logps else None,
                             policy_entropy=torch.stack(entropies) if entropies else None, critic_out=critic_out,
                             slow_values=slow_values)

    def _actor_loss(self, b: ImaginedBatch) -> tuple[torch.Tensor, float]:
        """REINFORCE  -ln π(a|s) sg(A) (discrete) or dynamics backprop -R/S (continuous), minus η H[π];
        and the mean entropy (a diagnostic)."""
        c = self.config
        if self.discrete:
            grad, eta = c.actor_grad_discrete, c.entropy_discrete
        else:
            grad, eta = c.actor_grad_continuous, c.entropy_continuous
        logp, entropy = b.policy_logp, b.policy_entropy
        if entropy is None or (grad == "reinforce" and logp is None):   # not cached by imagination
            logp, entropy = self.actor.logp_entropy(b.feats[:-1].detach(), b.actions)
        if grad == "reinforce":
            objective = logp * b.advantages
        else:
            objective = b.returns / self._scale
        return -(b.weights * (objective + eta * entropy)).mean(), float(entropy.detach().mean())

    def _critic_loss(self, b: ImaginedBatch) -> torch.Tensor:
        """The critic's loss of the λ-return (its head's NLL, or DOPS' Huber loss of its mean value, thesis
        eq. 5.2), plus (V3) the same loss towards the slow critic's output."""
        c = self.config
        states = b.feats[:-1].detach()
        out = b.critic_out if b.critic_out is not None else self.critic.net(states)
        if c.critic_loss == "huber":
            mean = self.critic.mean_of(out)
            loss_of = lambda target: F.huber_loss(mean, target.detach(), reduction="none", delta=1.0)  # noqa: E731
        else:
            loss_of = lambda target: self.critic.nll_of(out, target)  # noqa: E731
        loss = loss_of(b.returns.detach())
        if c.slow_critic_reg > 0:
            if b.slow_values is not None:
                slow = b.slow_values
            else:
                with torch.no_grad():
                    slow = self.slow_critic.mean(states)
            loss = loss + c.slow_critic_reg * loss_of(slow)
        return (b.weights * loss).mean()

    @torch.no_grad()
    def _update_slow_critic(self) -> None:
        c = self.config
        if self.wm_updates % c.slow_critic_period:
            return
        mix = 1.0 - c.slow_critic_decay
        for slow, fast in zip(self.slow_critic.parameters(), self.critic.parameters()):
            slow.mul_(1.0 - mix).add_(fast, alpha=mix)

    # -- checkpoints ----------------------------------------------------------------------------------------
    def _state(self, recorder) -> dict:
        return {
            "config": self.config.as_dict(),
            "nets": {name: getattr(self, name).state_dict()
                     for name in ("wm", "actor", "critic", "slow_critic", "wm_opt", "actor_opt", "critic_opt")},
            "retnorm": self.retnorm.state_dict(),
            "replay": self.replay.state_dict(),
            "rng": {"gen": self.gen.get_state(), "act_gen": self.act_gen.get_state(),
                    "np": self.rng.bit_generator.state, "py": self.py_random.getstate(),
                    "torch_global": torch.get_rng_state(), "np_global": np.random.get_state()},
            "counters": {"env_steps": self.env_steps, "wm_updates": self.wm_updates,
                         "policy_updates": self.policy_updates, "credit": self._credit, "last_ckpt": self._last_ckpt},
            "venv": cloudpickle.dumps(self.venv),
            "acting": {"obs": self._obs, "h": self._h, "z": self._z, "prev": self._prev, "first": self._first},
            "recorder": recorder.state_dict(),
            "diagnostics": {"rows": self.diagnostics, "window": self._window,
                            # only with a record: a plain run's checkpoint stays as it was
                            **({"replay": self.replay_record.state_dict()} if self.replay_record is not None
                               else {})},
        }

    def save(self, path, recorder) -> None:
        """Write the checkpoint atomically (temp file in the same folder, then ``os.replace``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + f".tmp{os.getpid()}")
        with open(tmp, "wb") as f:
            cloudpickle.dump(self._state(recorder), f)
        os.replace(tmp, path)

    def _restore(self, path, recorder) -> None:
        with open(path, "rb") as f:
            state = cloudpickle.load(f)
        if state["config"] != self.config.as_dict():
            raise ValueError(f"checkpoint {path} was written with another DreamerConfig")
        for name, value in state["nets"].items():
            getattr(self, name).load_state_dict(value)
        self.retnorm.load_state_dict(state["retnorm"])
        self.replay.load_state_dict(state["replay"])
        rng = state["rng"]
        self.gen.set_state(rng["gen"])
        self.act_gen.set_state(rng["act_gen"])
        self.rng.bit_generator.state = rng["np"]
        self.py_random.setstate(rng["py"])
        torch.set_rng_state(rng["torch_global"])
        np.random.set_state(rng["np_global"])
        counters = state["counters"]
        self.env_steps, self.wm_updates = counters["env_steps"], counters["wm_updates"]
        self.policy_updates, self._credit = counters["policy_updates"], counters["credit"]
        self._last_ckpt = counters["last_ckpt"]
        self.venv = cloudpickle.loads(state["venv"])
        acting = state["acting"]
        self._obs, self._h, self._z = acting["obs"], acting["h"], acting["z"]
        self._prev, self._first = acting["prev"], acting["first"]
        recorder.load_state_dict(state["recorder"])
        self.diagnostics, self._window = state["diagnostics"]["rows"], state["diagnostics"]["window"]
        if self.replay_record is not None:
            self.replay_record.load_state_dict(state["diagnostics"]["replay"])
