"""Curious Replay (Kauvar, Doyle, Zhou, Haber 2023): a replay selector that prefers what the world model has
seen least and predicts worst -- chapter 5's baseline, and the prioritised 80% of DOPS' world-model batches.

Each replayed step has the priority (the paper's eq. 1, its defaults c = 1e4, β = 0.7, α = 0.7, ε = 0.01)::

    p = c · β^visits + (|L| + ε)^α

``visits`` counts how often the step was in a sampled sequence, ``L`` is its world-model loss from the last
update that replayed it. A step enters at the largest priority given so far (so every new step is replayed soon).

*A sequence's priority is its start step's.* A sequence is drawn by drawing its start row with probability
proportional to that row's priority, among the rows that may start a sequence (:class:`~.replay.ValidStarts`).
Every step of a drawn sequence is visited and gets its loss written back, so each step's priority is kept up to
date as the start of the sequence beginning there. (The mean over a sequence's steps would need a sliding-window
sum of T priorities per start: T times the tree updates per replayed step, for a priority that moves the sampling
mass only by where sequences overlap.)

A :class:`SumTree` over every row of every sub-env's stream makes drawing a batch O(B log N) and writing back a
batch's priorities O(B·T log N). The reference implementation kept one env's stream; here the rows are the
replay's flat rows (``stream * stream_capacity + row``), all streams in one tree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from otta_lib.agents.dreamer.replay import ValidStarts


class SumTree:
    """Non-negative values over ``size`` leaves, with their total and inverse-CDF lookup in O(log size).

    ``set(indices, values)`` writes leaves (vectorised; parents are recomputed from their children, so no rounding
    drift accumulates), ``find(targets)`` returns, for each target in [0, total), the leaf whose cumulative range
    holds it.
    """

    def __init__(self, size: int):
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
            raise ValueError(f"a sum tree needs a positive number of leaves, got {size!r}")
        self.size = int(size)
        self.leaves = 1 << (self.size - 1).bit_length()
        self.nodes = np.zeros(2 * self.leaves, dtype=np.float64)   # node i has children 2i and 2i+1; root 1

    @property
    def total(self) -> float:
        return float(self.nodes[1])

    def values(self, indices=None) -> np.ndarray:
        leaves = self.nodes[self.leaves:self.leaves + self.size]
        return leaves.copy() if indices is None else leaves[np.asarray(indices)]

    def set(self, indices, values) -> None:
        indices = np.asarray(indices, dtype=np.int64).ravel()
        values = np.broadcast_to(np.asarray(values, dtype=np.float64), indices.shape)
        if indices.size == 0:
            return
        if indices.min() < 0 or indices.max() >= self.size:
            raise IndexError(f"sum tree leaves are 0..{self.size - 1}, got {indices.min()}..{indices.max()}")
        if not np.all(np.isfinite(values)) or (values < 0).any():
            raise ValueError("sum tree values must be finite and non-negative")
        self.nodes[indices + self.leaves] = values   # a repeated index keeps its last value
        node = np.unique((indices + self.leaves) >> 1)
        while node[0] >= 1:
            self.nodes[node] = self.nodes[2 * node] + self.nodes[2 * node + 1]
            if node[0] == 1:
                break
            node = np.unique(node >> 1)

    def find(self, targets) -> np.ndarray:
        targets = np.array(targets, dtype=np.float64, copy=True)
        node = np.ones(targets.shape, dtype=np.int64)
        while node[0] < self.leaves:
            left = 2 * node
            go_right = targets >= self.nodes[left]
            targets -= np.where(go_right, self.nodes[left], 0.0)
            node = left + go_right
        # rounding can send a target at the very end past the last non-empty leaf: step back to a non-empty one
        leaf = np.minimum(node - self.leaves, self.size - 1)
        empty = self.nodes[leaf + self.leaves] <= 0
        if empty.any():
            nonzero = np.flatnonzero(self.nodes[self.leaves:self.leaves + self.size] > 0)
            leaf[empty] = nonzero[np.clip(np.searchsorted(nonzero, leaf[empty]) - 1, 0, len(nonzero) - 1)]
        return leaf


@dataclass(frozen=True)
class CuriousReplayConfig:
    """The priority's constants (the paper's defaults) and which per-step feedback is its loss ``L``."""

    c: float = 1e4
    beta: float = 0.7
    alpha: float = 0.7
    eps: float = 0.01
    loss: str = "wm_loss"   # the world-model loss as optimised (free bits included), as the paper's code used it

    def __post_init__(self):
        for name in ("c", "eps"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"CuriousReplayConfig.{name} = {getattr(self, name)!r} must be >= 0")
        for name in ("beta", "alpha"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"CuriousReplayConfig.{name} = {getattr(self, name)!r} must be in [0, 1]")

    def priority(self, visits: np.ndarray, loss: np.ndarray) -> np.ndarray:
        return self.c * self.beta ** visits + (np.abs(loss) + self.eps) ** self.alpha


class CuriousReplaySelector:
    """The :class:`~.replay.Selector` of Curious Replay over a replay of ``num_streams`` streams of
    ``stream_capacity`` rows and sequences of ``seq_len`` (the :class:`~.replay.SequenceReplay`'s own sizes)."""

    def __init__(self, num_streams: int, stream_capacity: int, seq_len: int,
                 config: CuriousReplayConfig | None = None):
        self.config = config or CuriousReplayConfig()
        self.num_streams, self.stream_capacity, self.seq_len = num_streams, stream_capacity, seq_len
        size = num_streams * stream_capacity
        self.tree = SumTree(size)                      # priorities of the rows that may start a sequence, else 0
        self.priority = np.zeros(size, dtype=np.float64)
        self.visits = np.zeros(size, dtype=np.int64)
        self.written = np.zeros(num_streams, dtype=np.int64)   # rows ever written per stream
        self.max_priority = self.config.priority(np.zeros(1), np.zeros(1))[0]

    def on_write(self, flat_rows) -> None:
        """New rows enter at the largest priority so far and cannot start a sequence yet; the row ``seq_len - 1``
        before each now can."""
        rows = np.asarray(flat_rows, dtype=np.int64)
        self.priority[rows] = self.max_priority
        self.visits[rows] = 0
        self.tree.set(rows, 0.0)
        stream, position = np.divmod(rows, self.stream_capacity)
        self.written[stream] += 1
        ready = self.written[stream] >= self.seq_len
        start = stream * self.stream_capacity + (position - self.seq_len + 1) % self.stream_capacity
        self.tree.set(start[ready], self.priority[start[ready]])

    def sample(self, batch_size: int, valid: ValidStarts, rng: np.random.Generator) -> np.ndarray:
        if self.tree.total <= 0:
            raise ValueError("Curious Replay has no row that can start a sequence yet")
        return self.tree.find(rng.uniform(0.0, self.tree.total, size=batch_size))

    def update(self, indices, feedback) -> None:
        """Every step of every sampled sequence is visited once more and gets the priority of its new loss."""
        if "rows" not in feedback or self.config.loss not in feedback:
            raise ValueError(f"Curious Replay needs the feedback 'rows' and {self.config.loss!r}, got {sorted(feedback)}")
        rows = np.asarray(feedback["rows"], dtype=np.int64).ravel()
        loss = np.asarray(feedback[self.config.loss], dtype=np.float64).ravel()
        np.add.at(self.visits, rows, 1)
        rows, last = np.unique(rows[::-1], return_index=True)     # a row replayed twice keeps its latest loss
        loss = loss[::-1][last]
        priority = self.config.priority(self.visits[rows], loss)
        self.priority[rows] = priority
        self.max_priority = max(self.max_priority, float(priority.max()))
        can_start = self.tree.values(rows) > 0
        self.tree.set(rows[can_start], priority[can_start])

    def state_dict(self) -> dict:
        return {"nodes": self.tree.nodes.copy(), "priority": self.priority.copy(), "visits": self.visits.copy(),
                "written": self.written.copy(), "max_priority": self.max_priority}

    def load_state_dict(self, state) -> None:
        self.tree.nodes[...] = state["nodes"]
        self.priority[...], self.visits[...] = state["priority"], state["visits"]
        self.written[...], self.max_priority = state["written"], state["max_priority"]
