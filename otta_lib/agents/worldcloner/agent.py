"""WorldCloner (Chapter 6, Algorithm 6.2): PPO + an interval-rule world model, novelty detection and imagination.

Read top to bottom:

1. Every real step, :class:`TransitionRecorder` puts the symbolic transition ``(s, a, s')`` (with the outcome
   features of :mod:`.imagination`) into ``info``, before SB3's auto-reset loses the terminal state.
2. **learning** (the start): the rule model updates on every real transition and PPO trains as usual.
3. **frozen**: once the policy and the rules have *converged* -- no rule changed for ``rule_patience`` real
   steps, and :func:`policy_converged`: the 100-episode mean return cleared ``convergence_floor`` and improved by
   at most ``plateau_tolerance`` over ``plateau_rollouts`` rollouts -- learning stops: PPO no longer updates, the
   rules are frozen, and the :class:`.NoveltyDetector` watches every real transition against the rules'
   predictions. A return that merely stopped moving (a policy that never reaches the goal) is not convergence.
4. **adapting**: when the detector fires, learning resumes for both, and from then on every PPO update mixes
   real and imagined data: for every ``n_real`` real columns of the rollout buffer there are ``n_imagined``
   columns collected by the same policy in :class:`.ImaginedEnv` copies (``mix_ratio`` real =
   n_real / (n_real + n_imagined); thesis 0.6). The agent stays adapting for the rest of the run: Algorithm
   6.2 keeps ``PostNov <- PostNov OR Detect``, so nothing switches learning off again after a detection.

Real env steps (``num_timesteps``) count only real transitions; ``policy_updates`` counts every gradient step,
imagined data included, since update efficiency is a headline metric. :class:`ModeLog` records how many real
steps the run spent in each mode and the env step of every switch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback

from otta_lib import seeding
from otta_lib.agents.worldcloner.detection import DEFAULT_WINDOW
from otta_lib.agents.worldcloner.imagination import model_state
from otta_lib.agents.worldcloner.rules import NOVGRID_ACTIONS

_BUFFER_FIELDS = ("observations", "actions", "rewards", "returns", "episode_starts", "values", "log_probs",
                  "advantages")


@dataclass(frozen=True)
class WorldClonerConfig:
    """WorldCloner's own settings (PPO's are :class:`otta_lib.agents.ppo.PPOConfig`).

    ``convergence_floor`` (default 0.8): the 100-episode mean return that every rollout of the plateau window must
    reach before the policy may count as converged. NovGrid keeps MiniGrid's sparse reward, ``1 - 0.9 t / T`` on
    reaching the goal and 0 otherwise, so a mean of 0.8 needs the goal in at least 80% of episodes, and, if every
    episode succeeds, paths within 22% of the step limit ``T`` (80 steps on the 6x6 grids, 142 on the 8x8 ones,
    against optimal paths of about 3-30 steps). Every Chapter-6 source task is solved well above it by a converged
    PPO (about 0.95 on DoorKey-6x6, 0.97-0.99 on the lava maze); a policy that fails one episode in five, or a
    flat return of 0, is not "converged" and keeps learning. 0 restores the plateau-only test.

    ``detection_window`` (default ``DEFAULT_WINDOW`` of :mod:`.detection`, 2,000): the detector's ``n``
    consecutive violations (more than ``n`` failures) must fall within this many real transitions (all sub-envs
    together). A novelty on the converged path is met on nearly every episode; converged episodes last about 3
    (lava maze) to 30 (DoorKey-6x6) steps, so with 3 sub-envs the changed transition comes round every 3-30 real
    steps, and even full-length episodes (``T`` = 360 on the 6x6 grids) fit almost twice per sub-env into 2,000
    steps. In a DoorKeyChange pilot (6x6, a policy frozen at return 0.43 for 30k steps before the injection)
    consecutive violations of one rule after the injection came 3-252 steps apart, and the false detection
    that the window removes came from two violations 13,686 steps apart; 2,000 lies between.
    ``None`` is the unbounded count (the thesis's text, and the cause of false detections that added up rare
    off-path events over hundreds of thousands of steps).
    """

    mix_ratio: float = 0.6        # fraction of real data in each post-detection update (thesis: 60% real)
    detection_n: int = 2          # the detector's n (thesis: 2)
    rule_patience: int = 2000     # real steps without a rule change for the rules to count as converged
    plateau_rollouts: int = 5     # rollouts over which the policy's return must have stopped improving
    plateau_tolerance: float = 0.01  # the allowed rise over those rollouts, relative to the first of them
    convergence_floor: float = 0.8   # the return every rollout of the plateau must reach (see above)
    detection_window: int | None = DEFAULT_WINDOW  # real steps within which violations are consecutive

    def __post_init__(self):
        if isinstance(self.mix_ratio, bool) or not isinstance(self.mix_ratio, (int, float)) or \
                not 0.0 <= self.mix_ratio <= 1.0:
            raise ValueError(f"mix_ratio (η) must be in [0, 1], got {self.mix_ratio!r}")
        for name in ("detection_n", "rule_patience", "plateau_rollouts"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"WorldClonerConfig.{name} must be an int >= 1, got {value!r}")
        if isinstance(self.plateau_tolerance, bool) or not isinstance(self.plateau_tolerance, (int, float)) or \
                not self.plateau_tolerance >= 0:
            raise ValueError(f"WorldClonerConfig.plateau_tolerance must be a number >= 0, got "
                             f"{self.plateau_tolerance!r}")
        # NovGrid returns lie in [0, 1]: a floor above 1 would silently mean "never converge".
        if isinstance(self.convergence_floor, bool) or not isinstance(self.convergence_floor, (int, float)) or \
                not 0.0 <= self.convergence_floor <= 1.0:
            raise ValueError(f"WorldClonerConfig.convergence_floor must be in [0, 1] (NovGrid returns), got "
                             f"{self.convergence_floor!r}")
        window = self.detection_window
        if window is not None and (isinstance(window, bool) or not isinstance(window, int) or window < 1):
            raise ValueError(f"WorldClonerConfig.detection_window must be an int >= 1 or None, got {window!r}")

    def imagined_columns(self, n_real: int) -> int:
        """Imagined buffer columns so that real data is ``mix_ratio`` of each update (rounded)."""
        if self.mix_ratio == 0:
            raise ValueError("mix_ratio 0 means no real data at all; WorldCloner needs real transitions")
        return int(round(n_real * (1 - self.mix_ratio) / self.mix_ratio))

    def effective_mix_ratio(self, n_real: int) -> float:
        """The fraction of real data an update actually has with ``n_real`` real columns: ``mix_ratio`` rounded to
        whole imagined columns (4 real columns at the thesis's 0.6 give 3 imagined ones, so 4/7 = 0.571)."""
        return n_real / (n_real + self.imagined_columns(n_real))


def policy_converged(rollout_means: Sequence[float], config: WorldClonerConfig) -> bool:
    """Whether the policy has converged, from the 100-episode mean return at the end of each rollout.

    True when the last ``plateau_rollouts`` means all reach ``convergence_floor`` (performance) and none rose
    more than ``plateau_tolerance`` times the first of them above it (plateau). Without the floor, a flat return
    of 0 (a tolerance of 0 x 0) or a slow rise at a low return passed for convergence and froze a policy that
    had not learned the task; with it, a policy that plateaus below the floor keeps learning, as PPO would.
    """
    window = list(rollout_means)[-config.plateau_rollouts:]
    if len(window) < config.plateau_rollouts or min(window) < config.convergence_floor:
        return False
    return max(window) - window[0] <= config.plateau_tolerance * window[0]


MODES = ("learning", "frozen", "adapting")


class ModeLog:
    """Real env steps spent in each WorldCloner mode, and every switch between modes.

    ``switches`` is a list of ``{"env_step", "from", "to", "reason"}``, the first one the start (``from`` is
    ``None``); a switch at env step ``k`` means steps ``1..k`` were taken in the old mode and steps from ``k + 1``
    in the new one. ``steps`` counts real transitions per mode (all sub-envs), so its values add up to the run's
    real env steps.
    """

    def __init__(self):
        self.steps = dict.fromkeys(MODES, 0)
        self.switches: list[dict] = []

    @property
    def mode(self) -> str | None:
        return self.switches[-1]["to"] if self.switches else None

    def switch(self, env_step: int, mode: str, reason: str) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown WorldCloner mode {mode!r}; allowed: {list(MODES)}")
        if mode != self.mode:
            self.switches.append({"env_step": int(env_step), "from": self.mode, "to": mode, "reason": reason})

    def count(self, n_steps: int) -> None:
        """``n_steps`` real transitions taken in the current mode."""
        self.steps[self.mode] += int(n_steps)

    def steps_through(self, env_steps: np.ndarray) -> dict[str, np.ndarray]:
        """Per mode, the real steps spent in it up to and including each of ``env_steps`` (cumulative counts)."""
        env_steps = np.asarray(env_steps, dtype=np.int64)
        out = {mode: np.zeros(len(env_steps), dtype=np.int64) for mode in MODES}
        bounds = [s["env_step"] for s in self.switches[1:]] + [np.iinfo(np.int64).max]
        for switch, end in zip(self.switches, bounds):
            out[switch["to"]] += np.clip(np.minimum(env_steps, end) - switch["env_step"], 0, None)
        return out

    def mode_after(self, env_step: int) -> str:
        """The mode of the steps after env step ``env_step``: the one step ``env_step + 1`` is taken in. With
        ``env_step`` the injection step, the mode the novelty found the agent in."""
        if not self.switches:
            raise ValueError("this ModeLog has no switches: it records no mode at any env step")
        if env_step < self.switches[0]["env_step"]:
            raise ValueError(f"env_step {env_step} precedes the log's start at {self.switches[0]['env_step']}")
        return next(s["to"] for s in reversed(self.switches) if s["env_step"] <= env_step)

    def as_dict(self) -> dict:
        return {"steps": dict(self.steps), "switches": [dict(s) for s in self.switches]}

    @classmethod
    def from_dict(cls, record: dict) -> "ModeLog":
        """The log :meth:`as_dict` wrote (a manifest's ``modes``)."""
        log = cls()
        unknown = set(record["steps"]) - set(MODES)
        if unknown:
            raise ValueError(f"unknown WorldCloner mode(s) {sorted(unknown)} in the record; allowed: {list(MODES)}")
        log.steps.update({mode: int(n) for mode, n in record["steps"].items()})
        log.switches = [dict(s) for s in record["switches"]]
        return log


class DetectionLog(list):
    """The monitor's detections (a list of ``{"env_step", "phase", "reason", "transition"}`` dicts, the last the
    transition the detector fired on: :meth:`WorldClonerMonitor._transition_record`) with its :class:`ModeLog` as
    ``modes``, so that whoever takes the detections (the runner) also gets the mode record."""

    def __init__(self, modes: ModeLog):
        super().__init__()
        self.modes = modes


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
    """The rule-learning, convergence and detection half of Algorithm 6.2, run on every real step.

    It drives the model's mode (see the module docstring): ``learning`` until :func:`policy_converged` and the
    rules have settled, then ``frozen`` until the detector fires, then ``adapting`` for the rest of the run. A
    model handed over already frozen (``model.learning = False``, a policy the caller calls converged) starts
    in ``frozen``. ``mode_log`` (also ``detections.modes``) records the real steps spent in each mode.
    """

    def __init__(self, rules, config: WorldClonerConfig, detector):
        super().__init__()
        self.rules, self.config, self.detector = rules, config, detector
        self.last_rule_change = 0
        self.mode_log = ModeLog()
        self.detections = DetectionLog(self.mode_log)  # env step, phase and heuristic of every detection
        self.rollout_means: list[float] = []  # the 100-episode mean return at the end of each learning rollout
        self.returns: list[float] = []  # the return of every finished real training episode
        self._episode_returns = None

    @property
    def mode(self) -> str | None:
        return self.mode_log.mode

    def _model_mode(self) -> str:
        if self.mode == "adapting" or self.model.imagining:
            return "adapting"
        return "learning" if self.model.learning else "frozen"

    def _on_training_start(self) -> None:
        self._episode_returns = np.zeros(self.training_env.num_envs)
        # First call: the model's flags say where we start; later calls (learn() again) pick up a caller's change.
        self.mode_log.switch(self.num_timesteps, self._model_mode(), "start" if self.mode is None else "caller")

    def _on_step(self) -> bool:
        model = self.model
        # This vector step's transitions were all taken in the current mode; a detection below switches after.
        self.mode_log.count(self.training_env.num_envs)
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
                    self._on_detection(reason, info.get("phase"),
                                       self._transition_record(state, action, next_state, predicted, rule_id))
                    self.rules.update(state, action, next_state)
            if self.locals["dones"][i]:
                self.returns.append(float(self._episode_returns[i]))
                self._episode_returns[i] = 0.0
        return True

    def _transition_record(self, state, action, next_state, predicted, rule_id) -> dict:
        """What the detector fired on, in the rules' feature names: a detection before the injection is a false
        one, and this says which rule generalised wrongly (or which state had no rule) and on what."""
        names = self.rules.feature_names
        state, next_state = np.asarray(state), np.asarray(next_state)
        record = {"action": NOVGRID_ACTIONS[int(action)], "rule_id": None if rule_id is None else int(rule_id),
                  "state": {n: int(v) for n, v in zip(names, state)}}
        if predicted is None:
            record["predicted"] = None
            record["observed_change"] = {n: int(v) for n, v, v0 in zip(names, next_state, state) if v != v0}
        else:
            predicted = np.asarray(predicted)
            record["predicted"] = "differs"
            record["differs"] = {n: {"predicted": int(p), "observed": int(o)}
                                 for n, p, o in zip(names, predicted, next_state) if p != o}
        return record

    def _on_detection(self, reason: str, phase, transition: dict | None = None) -> None:
        """PostNov <- True: learn again, with imagination when there are imagined columns, until the run ends.
        ``transition`` (:meth:`_transition_record`) goes into the detection's record."""
        self.detections.append({"env_step": int(self.num_timesteps), "phase": phase, "reason": reason,
                                **({} if transition is None else {"transition": transition})})
        self.detector.reset()
        self.model.learning = True
        self.last_rule_change = self.num_timesteps
        # mix_ratio = 1 has no imagined columns: the agent adapts on real data only.
        if self.model.imagined_env is not None and not self.model.imagining:
            self.model.start_imagining()
        self.mode_log.switch(self.num_timesteps, "adapting", reason)

    def _on_rollout_end(self) -> None:
        # Only pre-detection learning can end in a freeze: once adapting, the agent adapts on (Algorithm 6.2).
        if self.mode != "learning" or len(self.returns) < 100:
            return
        self.rollout_means.append(float(np.mean(self.returns[-100:])))
        rules_settled = self.num_timesteps - self.last_rule_change >= self.config.rule_patience
        if rules_settled and policy_converged(self.rollout_means, self.config):
            self.model.learning = False  # converged: exploit, and watch for novelty
            self.mode_log.switch(self.num_timesteps, "frozen", "converged")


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
        # SB3's imagined.seed(s) would seed env j with s + j; derive the streams from the run's seed instead
        imagined._seeds = seeding.env_seeds(spec.seed, seeding.IMAGINED, imagined.num_envs)
    detector = NoveltyDetector(config.detection_n, window=config.detection_window)
    return venv, model, WorldClonerMonitor(rules, config, detector)
