"""What a Dreamer's replay and behaviour split did, for chapter 5's notebook: :class:`ReplayRecord`.

Chapter 5 claims that DOPS adapts faster because its world model replays post-novelty data sooner and its actor
and critic learn from different trajectories. Three things show that mechanism, and none can be recovered after
a run (the replay is not stored), so a run that should show them records them as it trains:

1. **The share of post-novelty data in the world-model batches** (``replay_post_share``): per update, the
   fraction of the B·T replayed steps whose episode was played after the injection (the env's
   ``info["novelty_phase"] > 0`` when the row was written; an episode running at the injection stays pre-novelty
   data, as the env keeps its task until the next reset). Beside it ``replay_post_stored``, the fraction of the
   replay's stored steps that are post-novelty: what a uniform sampler would replay on average, so a prioritised
   sampler shows as the gap between the two.
2. **The TD errors of the actor's and the critic's trajectories** (:func:`split_td_stats`): per update, the mean
   and the 10/50/90% quantiles of |δ| (the mean discount-weighted |R^λ - v| over a trajectory's horizon, the
   quantity DOPS sorts by) over the trajectories each learned from (``actor_td_*``, ``critic_td_*``) and the
   fraction of the imagined batch both learned from (``actor_critic_overlap``). DreamerV3's split gives both
   the whole batch (overlap 1); DOPS the lowest and the highest k (overlap W / (2 - W)), so the actor's |δ|
   is below the critic's.
3. **How often each replayed step was sampled against its age** (:meth:`ReplayRecord.visits_by_age`): every step
   of every sampled sequence is one visit (Curious Replay's count, kept here for every sampler alike); at the end
   of a run the steps still stored are binned by age, and the visits of steps overwritten before then are one
   total, so that the bins and it sum to all visits ever made (updates · B · T).

The per-update values (1 and 2, :data:`REPLAY_DIAGNOSTICS`) are averaged over the agent's diagnostics windows
like its own (:data:`~.agent.DIAGNOSTICS`) and become episode-table columns; the summary (3) goes to the run's
manifest as ``replay_visits_by_age``.
"""

from __future__ import annotations

import math

import numpy as np

QUANTILES = (0.1, 0.5, 0.9)   # of |δ| over each side's trajectories
_SUBSET_STATS = ("mean", *(f"q{round(100 * q)}" for q in QUANTILES))
#: The per-update values a :class:`ReplayRecord` adds to each diagnostics window (each window's mean).
REPLAY_DIAGNOSTICS = ("replay_post_share", "replay_post_stored",
                      *(f"{who}_td_{stat}" for who in ("actor", "critic") for stat in _SUBSET_STATS),
                      "actor_critic_overlap")
AGE_BINS = 20


def split_td_stats(td, actor_index, critic_index) -> dict[str, float]:
    """The |δ| statistics of one behaviour split: ``td`` (N,) the TD error of every imagined trajectory,
    ``actor_index`` / ``critic_index`` the trajectories (indices into ``td``) each side learned from.

    Returns ``actor_td_mean``, ``actor_td_q10``, ``actor_td_q50``, ``actor_td_q90`` and the critic's alike (numpy's
    linear quantiles over the subset, repeated indices counted as often as they appear, as the losses weigh
    them) and ``actor_critic_overlap``, the number of distinct trajectories in both over N.
    """
    td = np.abs(np.asarray(td, dtype=np.float64).ravel())
    out = {}
    for who, index in (("actor", actor_index), ("critic", critic_index)):
        subset = td[np.asarray(index, dtype=np.int64).ravel()]
        out[f"{who}_td_mean"] = float(subset.mean()) if subset.size else math.nan
        for q, stat in zip(QUANTILES, _SUBSET_STATS[1:]):
            out[f"{who}_td_{stat}"] = float(np.quantile(subset, q)) if subset.size else math.nan
    shared = np.intersect1d(np.asarray(actor_index), np.asarray(critic_index))
    out["actor_critic_overlap"] = len(shared) / len(td) if len(td) else math.nan
    return out


class ReplayRecord:
    """Per replay row (``size`` flat rows, :class:`~.replay.SequenceReplay`'s indexing): the env step it was
    written at, whether it is post-novelty data, and how often it was visited since; the agent calls
    :meth:`on_write` after every replay write, :meth:`on_sample` with every batch's rows and :meth:`on_split`
    with every behaviour split. ``last`` holds the latest update's :data:`REPLAY_DIAGNOSTICS`.

    It only reads what the agent hands it, draws no random number and changes nothing the agent trains on: an
    agent with a record trains bit for bit as one without.
    """

    def __init__(self, size: int):
        self.written_at = np.full(size, -1, dtype=np.int64)   # env step of the write; -1: never written
        self.post = np.zeros(size, dtype=bool)                # written from a post-novelty episode
        self.visits = np.zeros(size, dtype=np.int64)          # sampled since written
        self.stored = self.post_stored = 0                    # rows written, and of them post-novelty
        self.evicted_visits = 0                               # visits of rows since overwritten
        self.total_visits = 0
        self.last: dict[str, float] = {}

    def on_write(self, rows, env_step: int, phases) -> None:
        """``rows`` (flat) were just written at ``env_step`` from episodes of novelty phase ``phases`` (one each)."""
        rows = np.asarray(rows, dtype=np.int64)
        post = np.asarray(phases).reshape(rows.shape) > 0
        old = self.written_at[rows] >= 0
        self.evicted_visits += int(self.visits[rows].sum())
        self.stored += int((~old).sum())
        self.post_stored += int(post.sum()) - int(self.post[rows][old].sum())
        self.visits[rows] = 0
        self.written_at[rows] = env_step
        self.post[rows] = post

    def on_sample(self, rows) -> None:
        """The (B, T) flat rows of one world-model batch: one visit each (a row in two sequences gets two)."""
        rows = np.asarray(rows, dtype=np.int64)
        np.add.at(self.visits, rows.ravel(), 1)
        self.total_visits += rows.size
        self.last = {"replay_post_share": float(self.post[rows].mean()),
                     "replay_post_stored": self.post_stored / self.stored if self.stored else math.nan}

    def on_split(self, td, actor_index, critic_index) -> None:
        """One behaviour split's trajectories' TD errors and the trajectories each side got (:func:`split_td_stats`)."""
        self.last.update(split_td_stats(td, actor_index, critic_index))

    def visits_by_age(self, env_step: int, bins: int = AGE_BINS) -> dict:
        """The stored rows at ``env_step`` binned by age (``env_step`` minus their write's, in env steps over all
        sub-envs) into ``bins`` bins of ``age_bin_width`` steps from age 0: per bin ``age_lo`` (its lowest age),
        ``rows``, ``post_rows`` (post-novelty) and ``visits``; with ``evicted_visits`` and ``total_visits``,
        ``sum(visits) + evicted_visits == total_visits``. Plain ints and lists, for the manifest's JSON."""
        stored = self.written_at >= 0
        ages = env_step - self.written_at[stored]
        width = max(1, math.ceil((int(ages.max()) + 1) / bins)) if ages.size else 1
        which = ages // width    # < bins: the oldest age is below bins * width

        def count(weights=None) -> list[int]:
            weights = None if weights is None else weights.astype(np.float64)   # exact: counts are far below 2**53
            return np.bincount(which, weights, minlength=bins).astype(np.int64).tolist()
        return {"env_step": int(env_step), "age_bin_width": int(width),
                "age_lo": [int(width * i) for i in range(bins)], "rows": count(),
                "post_rows": count(self.post[stored]), "visits": count(self.visits[stored]),
                "evicted_visits": int(self.evicted_visits), "total_visits": int(self.total_visits)}

    def state_dict(self) -> dict:
        return {"written_at": self.written_at.copy(), "post": self.post.copy(), "visits": self.visits.copy(),
                "stored": self.stored, "post_stored": self.post_stored, "evicted_visits": self.evicted_visits,
                "total_visits": self.total_visits, "last": dict(self.last)}

    def load_state_dict(self, state: dict) -> None:
        self.written_at[...], self.post[...], self.visits[...] = state["written_at"], state["post"], state["visits"]
        self.stored, self.post_stored = state["stored"], state["post_stored"]
        self.evicted_visits, self.total_visits = state["evicted_visits"], state["total_visits"]
        self.last = dict(state["last"])
