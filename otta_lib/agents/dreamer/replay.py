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

    draw = selector.sample(batch_size, valid, rng)   # (B,) int64 flat start indices, each in valid -- or a
                                                     # Draw(indices, source, weight) (several samplers, weights)
    selector.update(indices, feedback)               # after the update that used them; feedback maps a name
                                                     # to a (B, T) array, one value per replayed step
    selector.on_write(flat_rows)                     # rows just (over)written: new data, forget old priorities
    selector.state_dict() / load_state_dict(state)   # picklable, for checkpoints

The agent's feedback (:data:`FEEDBACK`): ``"rows"``, the flat row of every replayed step, so a prioritiser can
keep per-step priorities without rebuilding them; ``"wm_loss"``, the per-step world-model loss as it is
optimised (free bits included, so a KL under the floor reads as a constant); its parts ``"decoder"``,
``"reward"``, ``"continue"`` (times its loss scale) and ``"kl"``, the raw KL(post || prior) before free bits;
``"aux/<name>"`` for each per-step aux loss of the bottleneck; ``"td_error"``, the mean weighted |λ-error| of
the imagined trajectory started from that step's posterior state; and whatever a behaviour split returns as
feedback of its own (:mod:`.behaviour`). A step 0 of a sequence starts from the initial state, not from the
state its history would give, so its loss is the least comparable with other steps'.

Extra per-step fields (``extra_fields={"concepts": ((k,), np.float32)}``) are stored beside the rows, written
by :meth:`SequenceReplay.add` and returned in every batch under their names (chapter 7's concept labels, taken
from the env's ``info``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Protocol, Sequence

import numpy as np

FEEDBACK = ("rows", "wm_loss", "decoder", "reward", "continue", "kl", "td_error")


@dataclass(frozen=True)
class Draw:
    """What a selector may return instead of bare indices: which sampler drew each row (``source``, (B,) int)
    and per-sample weights of the world-model loss (``weight``, (B,) or (B, T), both optional)."""

    indices: np.ndarray
    source: np.ndarray | None = None
    weight: np.ndarray | None = None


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


class MixtureSelector:
    """A batch drawn from several selectors, ``counts[i]`` rows from ``selectors[i]`` (DOPS: 80% Curious Replay,
    20% uniform). Every row says which one drew it (``Draw.source``); each selector gets the feedback of its own
    rows and every write."""

    def __init__(self, selectors: Sequence[Selector], counts: Sequence[int]):
        if len(selectors) != len(counts) or not selectors:
            raise ValueError(f"a mixture needs one count per selector, got {len(selectors)} selectors and "
                             f"counts {list(counts)}")
        if any(isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 0 for c in counts):
            raise ValueError(f"mixture counts must be non-negative ints, got {list(counts)}")
        self.selectors, self.counts = list(selectors), [int(c) for c in counts]
        self._bounds = np.cumsum([0, *self.counts])

    def sample(self, batch_size, valid, rng):
        if batch_size != self._bounds[-1]:
            raise ValueError(f"the mixture draws {self.counts} = {self._bounds[-1]} rows, the batch is {batch_size}")
        parts = [np.asarray(s.sample(c, valid, rng), dtype=np.int64) for s, c in zip(self.selectors, self.counts)
                 if c > 0]
        source = np.repeat(np.arange(len(self.counts)), self.counts)
        return Draw(np.concatenate(parts), source=source)

    def update(self, indices, feedback):
        for i, selector in enumerate(self.selectors):
            lo, hi = self._bounds[i], self._bounds[i + 1]
            if hi > lo:
                selector.update(indices[lo:hi], {name: value[lo:hi] for name, value in feedback.items()})

    def on_write(self, flat_rows):
        for selector in self.selectors:
            selector.on_write(flat_rows)

    def state_dict(self):
        return [s.state_dict() for s in self.selectors]

    def load_state_dict(self, state):
        for selector, part in zip(self.selectors, state):
            selector.load_state_dict(part)


_ROW_FIELDS = ("obs", "action", "reward", "is_first", "is_terminal")


class SequenceReplay:
    """Ring buffers of rows, one per sub-env; ``capacity`` is in steps over all streams."""

    def __init__(self, capacity: int, num_envs: int, obs_shape: tuple, obs_dtype, action_dim: int, seq_len: int,
                 selector: Selector | None = None, extra_fields: Mapping[str, tuple] | None = None):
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
        self.extra = {}
        for name, (shape, dtype) in (extra_fields or {}).items():
            if name in _ROW_FIELDS or name in ("rows", "source", "weight"):
                raise ValueError(f"extra field {name!r} would shadow a replay column; choose another name")
            self.extra[name] = np.zeros((size, *tuple(shape)), dtype=dtype)
        self.head = np.zeros(num_envs, dtype=np.int64)     # next row to write, per stream
        self.filled = np.zeros(num_envs, dtype=np.int64)
        self.selector = selector if selector is not None else UniformSelector(seq_len)
        self._steps = np.arange(seq_len)

    def add(self, envs: np.ndarray, obs, prev_action, reward, is_first, is_terminal,
            extra: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
        """Append one row to each stream in ``envs`` (distinct sub-env ids), values aligned with ``envs``;
        ``extra`` holds a value per stream for every declared extra field, and nothing else. Returns the flat
        rows written (aligned with ``envs``), as the selector's :meth:`~Selector.on_write` gets them."""
        envs = np.asarray(envs, dtype=np.int64)
        extra = extra or {}
        if set(extra) != set(self.extra):
            raise ValueError(f"extra fields {sorted(extra)} given, the replay stores {sorted(self.extra)}")
        rows = envs * self.stream_capacity + self.head[envs]
        for name, value in extra.items():
            value = np.asarray(value)
            if value.shape != (len(envs), *self.extra[name].shape[1:]):
                raise ValueError(f"extra field {name!r} has shape {value.shape}, expected "
                                 f"{(len(envs), *self.extra[name].shape[1:])}")
            self.extra[name][rows] = value
        self.obs[rows] = obs
        self.action[rows] = prev_action
        self.reward[rows] = reward
        self.is_first[rows] = is_first
        self.is_terminal[rows] = is_terminal
        self.head[envs] = (self.head[envs] + 1) % self.stream_capacity
        self.filled[envs] = np.minimum(self.filled[envs] + 1, self.stream_capacity)
        self.selector.on_write(rows)
        return rows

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
        """``(starts, batch)``: the start indices and the (B, T) rows of every column, ``"rows"`` (their flat
        rows), each extra field, and ``"source"`` / ``"weight"`` where the selector's draw gives them."""
        valid = self.valid_starts()
        draw = self.selector.sample(batch_size, valid, rng)
        if not isinstance(draw, Draw):
            draw = Draw(draw)
        starts = np.asarray(draw.indices, dtype=np.int64)
        if starts.shape != (batch_size,):
            raise ValueError(f"the selector drew indices of shape {starts.shape}, expected ({batch_size},)")
        rows = self.rows_of(starts)
        batch = {"obs": self.obs[rows], "action": self.action[rows], "reward": self.reward[rows],
                 "is_first": self.is_first[rows], "is_terminal": self.is_terminal[rows], "rows": rows}
        for name, column in self.extra.items():
            batch[name] = column[rows]
        if draw.source is not None:
            batch["source"] = np.asarray(draw.source, dtype=np.int64)
        if draw.weight is not None:
            weight = np.asarray(draw.weight, dtype=np.float32)
            if weight.shape not in ((batch_size,), (batch_size, self.seq_len)):
                raise ValueError(f"sample weights have shape {weight.shape}, expected ({batch_size},) or "
                                 f"{(batch_size, self.seq_len)}")
            batch["weight"] = weight
        return starts, batch

    def state_dict(self) -> dict:
        state = {"obs": self.obs, "action": self.action, "reward": self.reward, "is_first": self.is_first,
                 "is_terminal": self.is_terminal, "head": self.head, "filled": self.filled,
                 "selector": self.selector.state_dict()}
        if self.extra:   # only then: a checkpoint of a replay without extras stays as it was
            state["extra"] = self.extra
        return state

    def load_state_dict(self, state: dict) -> None:
        if sorted(state.get("extra", {})) != sorted(self.extra):
            raise ValueError(f"the checkpoint's replay stores extra fields {sorted(state.get('extra', {}))}, this "
                             f"one {sorted(self.extra)}")
        for name in ("obs", "action", "reward", "is_first", "is_terminal", "head", "filled"):
            getattr(self, name)[...] = state[name]
        for name, column in state.get("extra", {}).items():
            self.extra[name][...] = column
        self.selector.load_state_dict(state["selector"])
