"""The latent bottleneck -- the second seam (chapter 7's concept bottleneck changes it).

One module sits between the RSSM's ``feat = cat(h, z)`` and every consumer of it: decoder, reward, continue,
actor and critic. Contract::

    latent, aux_losses = bottleneck(feat)      # feat (..., feat_dim) -> latent (..., bottleneck.out_dim)
                                               # aux_losses: dict[str, scalar Tensor], may be empty

The bottleneck's parameters belong to the world model (they are trained by its optimiser), and during world-model
training every aux loss is added, unweighted, to the world-model loss (weight it inside the module). In
imagination (actor/critic) the aux losses are discarded. The module must be shape-preserving over the leading
axes and differentiable.
"""

from __future__ import annotations

import torch
from torch import nn


class Bottleneck(nn.Module):
    """Base class of a bottleneck: ``out_dim`` is the latent width consumers are built for."""

    out_dim: int

    def forward(self, feat: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        raise NotImplementedError


class IdentityBottleneck(Bottleneck):
    """The default: consumers see ``feat`` itself and no aux loss is added."""

    def __init__(self, feat_dim: int):
        super().__init__()
        self.out_dim = feat_dim

    def forward(self, feat):
        return feat, {}
