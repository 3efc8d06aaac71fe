"""The latent bottleneck -- the second seam (chapter 7's concept bottleneck changes it).

One module sits between the RSSM's ``feat = cat(h, z)`` and every consumer of it: decoder, reward, continue,
actor and critic. Contract::

    latent, aux_losses = bottleneck(feat, context)   # feat (..., feat_dim) -> latent (..., bottleneck.out_dim)
                                                     # aux_losses: dict[str, Tensor], may be empty

``context`` (a :class:`BottleneckContext`) says where the call comes from -- ``"train"`` (the world model's
step on a replayed batch, with the batch's extra per-step fields such as ``"concepts"``), ``"imagine"`` (the
actor-critic rollout) or ``"act"`` (acting and decoding, where ``interventions`` may force concepts).

The bottleneck's parameters belong to the world model (they are trained by its optimiser). During world-model
training every aux loss is added, unweighted, to the world-model loss (weight it inside the module): a scalar as
it is, a per-step tensor of the batch's leading shape (B, T) as its mean, and then it also reaches the replay
selector as per-step feedback ``"aux/<name>"``. In imagination and acting the aux losses are discarded. The
module must be shape-preserving over the leading axes and differentiable.

A bottleneck with concepts sets ``concepts`` to their number; only then may a caller intervene on them
(:meth:`~.agent.DreamerAgent.intervene`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import torch
from torch import nn

MODES = ("train", "imagine", "act")


@dataclass(frozen=True)
class BottleneckContext:
    """Where a bottleneck call comes from and what it may use besides the latent."""

    mode: str
    fields: Mapping[str, torch.Tensor] = field(default_factory=dict)   # train: the batch's extra fields (B, T, ...)
    interventions: Mapping[int, float] = field(default_factory=dict)   # act: concept index -> forced probability

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"bottleneck mode {self.mode!r} is not one of {MODES}")


IMAGINE = BottleneckContext("imagine")
ACT = BottleneckContext("act")


class Bottleneck(nn.Module):
    """Base class of a bottleneck: ``out_dim`` is the latent width consumers are built for, ``concepts`` the
    number of concepts a caller may intervene on (0: none)."""

    out_dim: int
    concepts: int = 0

    def forward(self, feat: torch.Tensor, context: BottleneckContext) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        raise NotImplementedError


class IdentityBottleneck(Bottleneck):
    """The default: consumers see ``feat`` itself and no aux loss is added."""

    def __init__(self, feat_dim: int):
        super().__init__()
        self.out_dim = feat_dim

    def forward(self, feat, context=None):
        return feat, {}
