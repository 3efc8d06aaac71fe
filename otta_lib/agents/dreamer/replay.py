"""Sequence replay with a pluggable *selector* -- the first seam (chapter 5's DOPS and Curious Replay change it).

Storage: one ring per sub-env of ``capacity // num_envs`` steps, numpy arrays (uint8 for pixels). Row t of a
stream holds the transition *into* observation x_t: (x_t, a_{t-1}, r_t, is_first_t, is_terminal_t), with
a_{t-1} = 0 and r_t = 0 at an episode's first step. An episode that ends writes its terminal observation as a
row of its own, then the next episode's first observation with ``is_first`` set.

Sequences of ``seq_len`` consecutive rows of one stream never cross that stream's write head (they never mix
the newest and the oldest data across the ring boundary), but they *may* cross episode boundaries: the rows
carry ``is_first`` and the RSSM resets its state there (DreamerV3's choice; :mod:`.rssm`).

A start position is named by one flat index, ``stream * stream_capacity + row``.

Selector contract (:class:`Selector`)::

    indices = selector.sample(batch_size, valid, rng)   # (B,) int64 flat start indices, each in valid
    selector.update(indices, feedback)                  # after the update that used them; feedback maps a
                                                        # name to a (B, T) float array, one value per step
    selector.on_write(flat_rows)                        # rows just (over)written: new data, forget old priorities
    selector.state_dict() / load_state_dict(state)      # picklable, for checkpoints

The agent's feedback names are ``"wm_loss"`` (per-step world-model loss) and ``"td_error"`` (mean |λ-error|
of the imagined trajectory started from that step's posterior state).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Protocol

import numpy as np


@dataclass(frozen=True)
class ValidStarts:
    """The start positions a selector may return: per stream, ``counts[s]`` consecutive logical offsets that
    begin at the stream's oldest row ``oldest[s]`` (modulo the stream capacity)."""

    counts: np.ndarray   # (E,) int64
    oldest: np.ndarray   # (E,) int64 physical row of the oldest valid start
    stream_capacity: int

    @property
    def total(self) -> int:
        return int(self.counts.sum())

    def take(self, ordinals: np.ndarray) -> np.ndarray:
        """Flat indices of the ``ordinals``-th valid starts (0 <= ordinal < total), vectorised."""
        ends = np.cumsum(self.counts)
        stream = np.searchsorted(ends, ordinals, side="right")
        offset = ordinals - (ends[stream] - self.counts[stream])
        row = (self.oldest[stream] + offset) % self.stream_capacity
        return stream * self.stream_capacity + row

    def all(self) -> np.ndarray:
        return self.take(np.arange(self.total))


class Selector(Protocol):
    def sample(self, batch_size: int, valid: ValidStarts, rng: np.random.Generator) -> np.ndarray: ...

    def update(self, indices: np.ndarray, feedback: Mapping[str, np.ndarray]) -> None: ...

    def on_write(self, flat_rows: np.ndarray) -> None: ...

    def state_dict(self): ...

    def load_state_dict(self, state) -> None: ...


class UniformSelector:
    """Uniform over every valid start (V2/V3's default sampler); ignores feedback, but checks its shape so a
    caller that breaks the contract fails here rather than in a prioritised selector later."""

    def __init__(self, seq_len: int):
        self.seq_len = seq_len
        self.updates = 0

    def sample(self, batch_size, valid, rng):
        return valid.take(rng.integers(0, valid.total, size=batch_size))

    def update(self, indices, feedback):
        for name, value in feedback.items():
            if np.shape(value) != (len(indices), self.seq_len):
                raise ValueError(f"feedback {name!r} has shape {np.shape(value)}, expected "
                                 f"{(len(indices), self.seq_len)}")
        self.updates += 1

    def on_write(self, flat_rows):
        pass

    def state_dict(self):
        return {"updates": self.updates}

    def load_state_dict(self, state):
        self.updates = state["updates"]


class SequenceReplay:
    """Ring buffers of rows, one per sub-env; ``capacity`` is in steps over all streams."""

    def __init__(self, capacity: int, num_envs: int, obs_shape: tuple, obs_dtype, action_dim: int, seq_len: int,
                 selector: Selector | None = None):
        self.stream_capacity = capacity // num_envs
        if self.stream_capacity < seq_len:
            raise ValueError(f"replay capacity {capacity} over {num_envs} sub-envs leaves {self.stream_capacity} "
                             f"steps per stream, less than one sequence of seq_len = {seq_len}")
        self.num_envs, self.seq_len = num_envs, seq_len
        size = num_envs * self.stream_capacity
        self.obs = np.zeros((size, *obs_shape), dtype=obs_dtype)
        self.action = np.zeros((size, action_dim), dtype=np.float32)
        self.reward = np.zeros(size, dtype=np.float32)
        self.is_first = np.zeros(size, dtype=bool)
        self.is_terminal = np.zeros(size, dtype=bool)
        self.head = np.zeros(num_envs, dtype=np.int64)     # next row to write, per stream
        self.filled = np.zeros(num_envs, dtype=np.int64)
        self.selector = selector if selector is not None else UniformSelector(seq_len)
        self._steps = np.arange(seq_len)

    def add(self, envs: np.ndarray, obs, prev_action, reward, is_first, is_terminal) -> None:
        """Append one row to each stream in ``envs`` (distinct sub-env ids), values aligned with ``envs``."""
        envs = np.asarray(envs, dtype=np.int64)
        rows = envs * self.stream_capacity + self.head[envs]
        self.obs[rows] = obs
        self.action[rows] = prev_action
        self.reward[rows] = reward
        self.is_first[rows] = is_first
        self.is_terminal[rows] = is_terminal
        self.head[envs] = (self.head[envs] + 1) % self.stream_capacity
        self.filled[envs] = np.minimum(self.filled[envs] + 1, self.stream_capacity)
        self.selector.on_write(rows)

    def __len__(self) -> int:
        return int(self.filled.sum())

    def valid_starts(self) -> ValidStarts:
        counts = np.maximum(self.filled - self.seq_len + 1, 0)
        full = self.filled == self.stream_capacity
        oldest = np.where(full, self.head, 0)     # a full ring's oldest row is the one about to be overwritten
        return ValidStarts(counts, oldest, self.stream_capacity)

    def can_sample(self) -> bool:
        return self.valid_starts().total > 0

    def rows_of(self, starts: np.ndarray) -> np.ndarray:
        """(B, T) flat rows of the sequences starting at flat indices ``starts``."""
        stream, row = np.divmod(starts, self.stream_capacity)
        return (stream * self.stream_capacity)[:, None] + (row[:, None] + self._steps) % self.stream_capacity

    def sample(self, batch_size: int, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
        valid = self.valid_starts()
        starts = np.asarray(self.selector.sample(batch_size, valid, rng), dtype=np.int64)
        rows = self.rows_of(starts)
        batch = {"obs": self.obs[rows], "action": self.action[rows], "reward": self.reward[rows],
                 "is_first": self.is_first[rows], "is_terminal": self.is_terminal[rows]}
        return starts, batch

    def state_dict(self) -> dict:
        return {"obs": self.obs, "action": self.action, "reward": self.reward, "is_first": self.is_first,
                "is_terminal": self.is_terminal, "head": self.head, "filled": self.filled,
                "selector": self.selector.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        for name in ("obs", "action", "reward", "is_first", "is_terminal", "head", "filled"):
            getattr(self, name)[...] = state[name]
        self.selector.load_state_dict(state["selector"])
