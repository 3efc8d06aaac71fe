"""Shared toys for the Dreamer tests: a corridor env, a deterministic chain env, a fake recorder."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class Corridor(gym.Env):
    """Start at cell 0 of ``n``; action 1 steps right, 0 left; reaching cell n-1 ends the episode with reward 1.
    A random walk rarely makes it within ``limit`` steps; walking right does in n-1."""

    def __init__(self, n: int = 7, limit: int = 12, pixels: bool = False):
        self.n, self.limit, self.pixels = n, limit, pixels
        self.observation_space = (gym.spaces.Box(0, 255, (8, 8, 3), np.uint8) if pixels
                                  else gym.spaces.Box(0, 1, (n,), np.float32))
        self.action_space = gym.spaces.Discrete(2)

    def _obs(self):
        if self.pixels:
            img = np.zeros((8, 8, 3), np.uint8)
            img[self.pos % 8, :, 0] = 255
            return img
        obs = np.zeros(self.n, np.float32)
        obs[self.pos] = 1.0
        return obs

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.pos, self.t = 0, 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        self.pos = min(self.n - 1, self.pos + 1) if int(action) == 1 else max(0, self.pos - 1)
        done = self.pos == self.n - 1
        return self._obs(), float(done), done, self.t >= self.limit and not done, {}


class Chain(gym.Env):
    """Deterministic: the observation cycles through 4 one-hot states whatever the action; reward = state / 3."""

    def __init__(self, continuous: bool = False):
        self.observation_space = gym.spaces.Box(0, 1, (4,), np.float32)
        self.action_space = (gym.spaces.Box(-1, 1, (2,), np.float32) if continuous else gym.spaces.Discrete(3))

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.s, self.t = 0, 0
        return np.eye(4, dtype=np.float32)[0], {}

    def step(self, action):
        self.s, self.t = (self.s + 1) % 4, self.t + 1
        return np.eye(4, dtype=np.float32)[self.s], self.s / 3.0, False, self.t >= 16, {}


class FakeRecorder:
    """Appends (env_step, sub-env, return, length, phase) per finished episode; may raise at a given step."""

    def __init__(self, raise_at: int | None = None):
        self.episodes, self.raise_at, self.calls = [], raise_at, 0
        self._ret = self._len = None

    def step(self, env_step, rewards, dones, infos, phase):
        self.calls += 1
        if self._ret is None:
            self._ret, self._len = np.zeros(len(rewards)), np.zeros(len(rewards), int)
        self._ret += rewards
        self._len += 1
        for i in np.flatnonzero(dones):
            self.episodes.append((int(env_step), int(i), float(self._ret[i]), int(self._len[i]), phase))
            self._ret[i], self._len[i] = 0.0, 0
        if self.raise_at is not None and env_step >= self.raise_at:
            raise KeyboardInterrupt(f"killed at {env_step}")

    def state_dict(self):
        return {"episodes": list(self.episodes), "ret": None if self._ret is None else self._ret.copy(),
                "len": None if self._len is None else self._len.copy(), "calls": self.calls}

    def load_state_dict(self, state):
        self.episodes, self._ret, self._len = list(state["episodes"]), state["ret"], state["len"]
        self.calls = state["calls"]


def vec(make, n=2):
    from stable_baselines3.common.vec_env import DummyVecEnv

    return DummyVecEnv([make] * n)


def test_corridor_random_walk_rarely_succeeds():
    env, rng, wins = Corridor(), np.random.default_rng(0), 0
    for _ in range(300):
        env.reset()
        done = False
        while not done:
            _, r, term, trunc, _ = env.step(int(rng.integers(2)))
            wins += r
            done = term or trunc
    assert wins / 300 < 0.35


import pytest  # noqa: E402
import torch  # noqa: E402


@pytest.fixture
def one_thread():
    """The Dreamer tests run with one torch thread (the machine is shared; 2 threads are ~20x slower there)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
