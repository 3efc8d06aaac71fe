"""The imagined batch and the behaviour split -- the third seam (chapter 5's DOPS changes it).

After imagination, everything the actor and critic losses need is one plain :class:`ImaginedBatch` whose
arrays are laid out (time, trajectory). A :class:`BehaviourSplit` strategy receives it and returns the batch the
actor learns from and the batch the critic learns from; it may select trajectories (axis 1) with
:meth:`ImaginedBatch.take`, reweight them (``weights``), or pass the same batch to both. Contract::

    actor_batch, critic_batch = split(batch)      # both ImaginedBatch; take() keeps shapes consistent
    actor_batch, critic_batch, feedback = split(batch)   # ... and feedback of its own for the replay selector:
                                                         # name -> (N,) values, one per imagined trajectory

A split's feedback reaches the selector with the agent's (:mod:`.replay`), reshaped to the replayed (B, T) of
the steps the trajectories started from (DOPS writes its TD-error priorities back this way); its names must not
be the agent's own.

Gradient semantics are the caller's: ``feats``/``returns`` carry the graph needed for dynamics backprop
(continuous actions); everything else is detached. ``start_index`` maps trajectory n back to the replayed
(batch row, time step) it started from, as the flat index b * T + t, and ``source`` (when the batch was drawn
from several samplers) which sampler drew that row.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch


@dataclass
class ImaginedBatch:
    feats: torch.Tensor        # (H+1, N, F) latents after the bottleneck, s_0 = the replayed posterior state
    actions: torch.Tensor      # (H, N, A) actions a_0..a_{H-1} (one-hot for discrete)
    rewards: torch.Tensor      # (H, N) predicted r_{t+1}, the reward of the transition out of s_t
    continues: torch.Tensor    # (H+1, N) continue probabilities; row 0 is the replayed step's 1 - is_terminal
    values: torch.Tensor       # (H+1, N) critic (V2: target critic) values of s_0..s_H
    returns: torch.Tensor      # (H, N) λ-returns R_0..R_{H-1}
    advantages: torch.Tensor   # (H, N) (R_t - v(s_t)) / max(1, S) (V3) or R_t - v(s_t) (V2); detached
    weights: torch.Tensor      # (H, N) cumulative discount weights (detached)
    start_index: torch.Tensor  # (N,) flat (b, t) index of the replayed start state
    # Network outputs computed during imagination and reused by the losses (None where not cached): they carry
    # the graph to the actor's / critic's parameters, so a split must only index them (take() does).
    policy_logp: torch.Tensor | None = None     # (H, N) ln π(a_t | s_t)
    policy_entropy: torch.Tensor | None = None  # (H, N) H[π(· | s_t)]
    critic_out: torch.Tensor | None = None      # (H, N, bins or 1) critic outputs at s_0..s_{H-1}
    slow_values: torch.Tensor | None = None     # (H, N) slow-critic values at s_0..s_{H-1} (detached)
    source: torch.Tensor | None = None          # (N,) which sampler drew the start state's row (a mixture's)

    @property
    def size(self) -> int:
        return self.feats.shape[1]

    def take(self, index: torch.Tensor) -> "ImaginedBatch":
        """The sub-batch of trajectories ``index`` (a LongTensor or bool mask over N)."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None:
                out[f.name] = value[index] if f.name in ("start_index", "source") else value[:, index]
        return replace(self, **out)


class BehaviourSplit:
    """Default strategy: actor and critic both learn from every imagined trajectory (V2/V3)."""

    def __call__(self, batch: ImaginedBatch) -> tuple[ImaginedBatch, ImaginedBatch]:
        return batch, batch

