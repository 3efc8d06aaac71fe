"""WorldCloner (Chapter 6, Algorithm 6.2): PPO + an interval-rule world model, novelty detection and imagination.

Read top to bottom:

1. Every real step, :class:`TransitionRecorder` puts the symbolic transition ``(s, a, s')`` (with the outcome
   features of :mod:`.imagination`) into ``info``, before SB3's auto-reset loses the terminal state.
2. While *learning*, the rule model updates on every real transition and PPO trains as usual.
3. Once the policy and the rules have *converged* (no rule changed for ``rule_patience`` real steps and the
   100-episode mean return improved by less than ``plateau_tolerance`` over ``plateau_rollouts`` rollouts),
   learning stops: PPO no longer updates, the rules are frozen, and the :class:`.NoveltyDetector` watches every
   real transition against the rules' predictions.
4. When it fires, learning resumes for both, and from then on every PPO update mixes real and imagined data:
   for every ``n_real`` real columns of the rollout buffer there are ``n_imagined`` columns collected by the same
   policy in :class:`.ImaginedEnv` copies (``mix_ratio`` real = n_real / (n_real + n_imagined); thesis 0.6).

Real env steps (``num_timesteps``) count only real transitions; ``policy_updates`` counts every gradient step,
imagined data included, since update efficiency is a headline metric.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback

from otta_lib.agents.worldcloner.imagination import model_state

_BUFFER_FIELDS = ("observations", "actions", "rewards", "returns", "episode_starts", "values", "log_probs",
                  "advantages")


@dataclass(frozen=True)
class WorldClonerConfig:
    """WorldCloner's own settings (PPO's are :class:`otta_lib.agents.ppo.PPOConfig`)."""

    mix_ratio: float = 0.6        # fraction of real data in each post-detection update (thesis: 60% real)
    detection_n: int = 2          # the detector's n (thesis: 2)
    rule_patience: int = 2000     # real steps without a rule change for the rules to count as converged
    plateau_rollouts: int = 5     # rollouts over which the policy's return must have stopped improving
    plateau_tolerance: float = 0.01

    def __post_init__(self):
        if isinstance(self.mix_ratio, bool) or not isinstance(self.mix_ratio, (int, float)) or \
                not 0.0 <= self.mix_ratio <= 1.0:
            raise ValueError(f"mix_ratio (η) must be in [0, 1], got {self.mix_ratio!r}")
        for name in ("detection_n", "rule_patience", "plateau_rollouts"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"WorldClonerConfig.{name} must be an int >= 1, got {value!r}")

    def imagined_columns(self, n_real: int) -> int:
        """Imagined buffer columns so that real data is ``mix_ratio`` of each update (rounded)."""
        if self.mix_ratio == 0:
            raise ValueError("mix_ratio 0 means no real data at all; WorldCloner needs real transitions")
        return int(round(n_real * (1 - self.mix_ratio) / self.mix_ratio))


class TransitionRecorder(gym.Wrapper):
    """Adds ``info["transition"] = (s, a, s')`` (world-model states) to every step of a NovGrid env.

    ``on_reset(env)`` is called after every reset (WorldCloner uses it to collect imagination start states).
    Wrap a :class:`~otta_lib.novgrid.NoveltyInjection` directly, before any observation wrapper.
    """

    def __init__(self, env, on_reset=None):
        super().__init__(env)
        self.on_reset = on_reset
        self._state = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._state = self.env.get_wrapper_attr("symbolic_features")()
        if self.on_reset is not None:
            self.on_reset(self.env)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        after = self.env.get_wrapper_attr("symbolic_features")()
        info["transition"] = (model_state(self._state), int(action), model_state(after, terminated, reward > 0))
        self._state = after
        return obs, reward, terminated, truncated, info


class _Silent(BaseCallback):
    def _on_step(self) -> bool:
        return True


class WorldClonerPPO(PPO):
    """SB3 PPO that can stop learning, and whose updates can mix in rollouts from an imagined vector env."""

    def __init__(self, *args, imagined_env=None, **kwargs):
        super().__init__(*args, **kwargs)
        self.learning = True
        self.imagining = False
        self.imagined_env = imagined_env
        self._real_buffer = self.rollout_buffer
        self._imagined_state = None
        self.gradient_steps = 0

    def start_imagining(self) -> None:
        if self.imagined_env is None:
            raise ValueError("WorldClonerPPO was built without an imagined env")
        n_imagined = self.imagined_env.num_envs
        kwargs = dict(device=self.device, gamma=self.gamma, gae_lambda=self.gae_lambda)
        self._imagined_buffer = RolloutBuffer(self.n_steps, self.observation_space, self.action_space,
                                              n_envs=n_imagined, **kwargs)
        self._mixed_buffer = RolloutBuffer(self.n_steps, self.observation_space, self.action_space,
                                           n_envs=self.n_envs + n_imagined, **kwargs)
        self._imagined_state = (self.imagined_env.reset(), np.ones(n_imagined, dtype=bool))
        self.imagining = True

    def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps) -> bool:
        if not super().collect_rollouts(env, callback, self._real_buffer, n_rollout_steps):
            return False
        self.rollout_buffer = self._real_buffer
        if self.imagining:
            self._collect_imagined(n_rollout_steps)
            self.rollout_buffer = self._mix()
        return True

    def _collect_imagined(self, n_steps: int) -> None:
        # Collect with the same policy, but as if on another env: swap the per-env state in and out, and keep
        # the real step counter, which must count real transitions only.
        real_state = (self._last_obs, self._last_episode_starts, self.num_timesteps)
        self._last_obs, self._last_episode_starts = self._imagined_state
        silent = _Silent()
        silent.init_callback(self)
        super().collect_rollouts(self.imagined_env, silent, self._imagined_buffer, n_steps)
        self._imagined_state = (self._last_obs, self._last_episode_starts)
        self._last_obs, self._last_episode_starts, self.num_timesteps = real_state

    def _mix(self) -> RolloutBuffer:
        mixed = self._mixed_buffer
        for name in _BUFFER_FIELDS:
            setattr(mixed, name, np.concatenate([getattr(self._real_buffer, name),
                                                 getattr(self._imagined_buffer, name)], axis=1))
        mixed.pos, mixed.full, mixed.generator_ready = self.n_steps, True, False
        return mixed

    def train(self) -> None:
        if self.learning:
            # Gradient steps of this update: a mixed buffer has more columns, hence more minibatches.
            buffer = self.rollout_buffer
            self.gradient_steps += self.n_epochs * -(-buffer.buffer_size * buffer.n_envs // self.batch_size)
            super().train()


class WorldClonerMonitor(BaseCallback):
    """The rule-learning, convergence and detection half of Algorithm 6.2, run on every real step."""

    def __init__(self, rules, config: WorldClonerConfig, detector):
        super().__init__()
        self.rules, self.config, self.detector = rules, config, detector
        self.last_rule_change = 0
        self.detections: list[dict] = []  # env step, phase and heuristic of every detection
        self._returns: list[float] = []
        self._episode_returns = None
        self._plateau: list[float] = []

    def _on_training_start(self) -> None:
        self._episode_returns = np.zeros(self.training_env.num_envs)

    def _on_step(self) -> bool:
        model = self.model
        self._episode_returns += self.locals["rewards"]
        for i, info in enumerate(self.locals["infos"]):
            state, action, next_state = info["transition"]
            if model.learning:
                if self.rules.update(state, action, next_state).name != "NO_CHANGE":
                    self.last_rule_change = self.num_timesteps
            else:
                predicted, rule_id = self.rules.predict_with_rule(state, action)
                reason = self.detector.observe(state, rule_id, predicted, next_state)
                if reason is not None:
                    self._on_detection(reason, info.get("phase"))
                    self.rules.update(state, action, next_state)
            if self.locals["dones"][i]:
                self._returns.append(float(self._episode_returns[i]))
                self._episode_returns[i] = 0.0
        return True

    def _on_detection(self, reason: str, phase) -> None:
        self.detections.append({"env_step": int(self.num_timesteps), "phase": phase, "reason": reason})
        self.detector.reset()
        self.model.learning = True
        self.last_rule_change = self.num_timesteps
        self._plateau.clear()
        if not self.model.imagining:
            self.model.start_imagining()

    def _on_rollout_end(self) -> None:
        if not self.model.learning or len(self._returns) < 100:
            return
        self._plateau.append(float(np.mean(self._returns[-100:])))
        window = self._plateau[-self.config.plateau_rollouts:]
        rules_settled = self.num_timesteps - self.last_rule_change >= self.config.rule_patience
        policy_settled = (len(window) == self.config.plateau_rollouts
                          and max(window) - window[0] <= self.config.plateau_tolerance * max(abs(window[0]), 1e-9))
        if rules_settled and policy_settled:
            self.model.learning = False  # converged: exploit, and watch for novelty


def make_worldcloner(spec, ppo_config, config: WorldClonerConfig, env_kwargs: dict):
    """The real vector env, the WorldCloner PPO (with its imagined env) and its monitor callback for ``spec``.

    Real sub-envs run in one process (DummyVecEnv): they hand their start states to the imagined envs directly.
    """
    from minigrid.wrappers import ImgObsWrapper
    from stable_baselines3.common.vec_env import DummyVecEnv

    from otta_lib.agents.worldcloner.detection import NoveltyDetector
    from otta_lib.agents.worldcloner.imagination import ImaginedEnv, model_feature_names
    from otta_lib.agents.worldcloner.rules import RuleModel
    from otta_lib.novgrid import make_novgrid_env, make_novgrid_sb3_vec_env

    flatten = gym.wrappers.FlattenObservation
    template = make_novgrid_env(spec.novelty, spec.env, spec.size, injection_step=spec.pre_steps, **env_kwargs)
    rules = RuleModel.for_names(model_feature_names(template.symbolic_layout))
    n_imagined = config.imagined_columns(spec.n_envs)
    starts: list = []  # the most recent real start states, shared by the imagined envs
    imagined_envs = [ImaginedEnv(template, rules, starts=starts) for _ in range(max(n_imagined, 1))]
    venv = make_novgrid_sb3_vec_env(
        spec.novelty, spec.n_envs, spec.env, spec.size, injection_step=spec.pre_steps, **env_kwargs,
        wrappers=(lambda e: TransitionRecorder(e, on_reset=imagined_envs[0].add_start), ImgObsWrapper, flatten))
    imagined = DummyVecEnv([lambda e=e: flatten(ImgObsWrapper(e)) for e in imagined_envs[:n_imagined]]) \
        if n_imagined else None
    model = WorldClonerPPO("MlpPolicy", venv, imagined_env=imagined, seed=spec.seed, verbose=0, device="cpu",
                           **ppo_config.as_dict())
    if imagined is not None:
        imagined.seed(spec.seed + 7919)
    return venv, model, WorldClonerMonitor(rules, config, NoveltyDetector(config.detection_n))
