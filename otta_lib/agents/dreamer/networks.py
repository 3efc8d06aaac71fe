"""Building blocks: MLPs (Linear → LayerNorm → SiLU, V3 App. B), conv encoder/decoder for pixels, MLP
encoder/decoder for vectors, and the distribution heads' output layers (zero-initialised where V3 says so)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from otta_lib.agents.dreamer.config import DreamerConfig


def activation(config: DreamerConfig) -> type[nn.Module]:
    return nn.SiLU if config.activation == "silu" else nn.ELU


def mlp(inp: int, units: int, layers: int, config: DreamerConfig, out: int | None = None,
        zero_out: bool = False) -> nn.Sequential:
    """``layers`` × (Linear → [LayerNorm] → act), then an optional output Linear (zero-initialised if asked).

    Hidden Linears drop their bias when a LayerNorm follows (the norm's shift replaces it).
    """
    act, mods, width = activation(config), [], inp
    for _ in range(layers):
        mods += [nn.Linear(width, units, bias=not config.norm)]
        if config.norm:
            mods.append(nn.LayerNorm(units, eps=1e-3))
        mods.append(act())
        width = units
    if out is not None:
        head = nn.Linear(width, out)
        if zero_out:
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)
        mods.append(head)
    return nn.Sequential(*mods)


@dataclass
class OneHotFeat:
    """A model state ``cat(h, z)`` that also knows where z's ones are, so that a Linear over it can add up the
    S weight columns the ones select instead of multiplying S·K mostly-zero inputs (S·K = 1024 of the 1280
    inputs at size XS). ``z`` is the straight-through one-hot (its value is a one-hot; its graph, if any, goes to
    the probabilities), ``index`` (.., S) the flat column s·K + k of each latent's class. Used in imagination,
    where the same states feed the actor, the reward / continue heads and both critics."""

    h: torch.Tensor
    z: torch.Tensor
    index: torch.Tensor

    @property
    def dense(self) -> torch.Tensor:
        return torch.cat([self.h, self.z], -1)


def onehot_index(z: torch.Tensor, classes: int) -> torch.Tensor:
    """Flat column indices (.., S) of the ones of a (.., S·K) one-hot."""
    stoch = z.shape[-1] // classes
    k = z.detach().reshape(*z.shape[:-1], stoch, classes).argmax(-1)
    return k + torch.arange(stoch) * classes


class _OneHotLinear(torch.autograd.Function):
    """``cat(dense, onehot) @ weight.T`` (or ``cat(onehot, dense)`` with ``onehot_first``) for 2-D inputs whose
    one-hot part is given by its column ``index`` (N, S): the one-hot product is a sum of S weight columns per
    row (``embedding_bag``). Backward gives the ordinary Linear's gradients: to the dense part and to the
    one-hot (for straight-through / dynamics backprop) by dense matmuls, and to the weight's one-hot columns by
    adding each row's output gradient into the S columns it selected (``index_add_``, once per latent), which
    is 1.3-2.4x faster than ``dy.T @ onehot`` at size XS."""

    @staticmethod
    def forward(ctx, dense, onehot, index, weight, onehot_first):
        n_hot = onehot.shape[-1]
        w_hot, w_dense = ((weight[:, :n_hot], weight[:, n_hot:]) if onehot_first
                          else (weight[:, dense.shape[-1]:], weight[:, :dense.shape[-1]]))
        ctx.save_for_backward(dense, index, weight)
        ctx.onehot_first, ctx.n_hot = onehot_first, n_hot
        return torch.addmm(F.embedding_bag(index, w_hot.t().contiguous(), mode="sum"), dense, w_dense.t())

    @staticmethod
    def backward(ctx, dy):
        dense, index, weight = ctx.saved_tensors
        n_hot, first = ctx.n_hot, ctx.onehot_first
        w_hot, w_dense = ((weight[:, :n_hot], weight[:, n_hot:]) if first
                          else (weight[:, dense.shape[-1]:], weight[:, :dense.shape[-1]]))
        g_dense = dy @ w_dense if ctx.needs_input_grad[0] else None
        g_hot = dy @ w_hot if ctx.needs_input_grad[1] else None
        g_w = None
        if ctx.needs_input_grad[3]:
            g_hot_w = dy.new_zeros(n_hot, dy.shape[-1])
            for s in range(index.shape[-1]):
                g_hot_w.index_add_(0, index[:, s], dy)
            parts = (g_hot_w.t(), dy.t() @ dense)
            g_w = torch.cat(parts if first else parts[::-1], -1)
        return g_dense, g_hot, None, g_w, None


def onehot_linear(linear: nn.Linear, dense: torch.Tensor, onehot: torch.Tensor, index: torch.Tensor,
                  onehot_first: bool = False) -> torch.Tensor:
    """``linear(cat(dense, onehot))`` (or ``cat(onehot, dense)``) via :class:`_OneHotLinear`, any leading axes."""
    lead = dense.shape[:-1]
    y = _OneHotLinear.apply(dense.reshape(-1, dense.shape[-1]), onehot.reshape(-1, onehot.shape[-1]),
                            index.reshape(-1, index.shape[-1]), linear.weight, onehot_first)
    if linear.bias is not None:
        y = y + linear.bias
    return y.reshape(*lead, -1)


def run_mlp(net: nn.Sequential, x) -> torch.Tensor:
    """``net(x)``; for a :class:`OneHotFeat` the first Linear takes the one-hot shortcut."""
    if isinstance(x, OneHotFeat):
        return net[1:](onehot_linear(net[0], x.h, x.z, x.index))
    return net(x)


class VectorEncoder(nn.Module):
    """Vector observations → embedding; symlog'd first in V3 (§2 "symlog predictions")."""

    def __init__(self, obs_dim: int, config: DreamerConfig):
        super().__init__()
        self.symlog = config.symlog_inputs
        self.net = mlp(obs_dim, config.size.units, max(config.size.layers, 1), config)
        self.out_dim = config.size.units

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(torch.sign(obs) * torch.log1p(obs.abs()) if self.symlog else obs)


class VectorDecoder(nn.Module):
    """feat → the vector observation's mean (in symlog space for V3)."""

    def __init__(self, inp: int, obs_dim: int, config: DreamerConfig):
        super().__init__()
        self.net = mlp(inp, config.size.units, max(config.size.layers, 1), config, out=obs_dim)

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        return self.net(feat)


class _ChannelNorm(nn.Module):
    """LayerNorm over (C, H, W) of a conv map (GroupNorm with one group), applied before the activation."""

    def __init__(self, channels: int):
        super().__init__()
        self.norm = nn.GroupNorm(1, channels, eps=1e-3)

    def forward(self, x):
        return self.norm(x)


class ConvEncoder(nn.Module):
    """(.., H, W, C) uint8 → embedding: ``stages`` × (Conv k4 s2 → norm → act), channels depth·2^i (V3 App. B).

    Pixels enter as x / 255 - 0.5. The flattened final map is the embedding.
    """

    def __init__(self, shape: tuple[int, int, int], stages: int, config: DreamerConfig):
        super().__init__()
        height, width, channels = shape
        act, depth, mods = activation(config), config.size.cnn_depth, []
        for i in range(stages):
            out = depth * 2 ** i
            mods += [nn.Conv2d(channels, out, 4, 2, 1, bias=not config.norm)]
            if config.norm:
                mods.append(_ChannelNorm(out))
            mods.append(act())
            channels = out
        self.net = nn.Sequential(*mods)
        self.out_dim = channels * (height // 2 ** stages) * (width // 2 ** stages)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        lead = obs.shape[:-3]
        x = obs.reshape(-1, *obs.shape[-3:]).permute(0, 3, 1, 2).float().div_(255.0).sub_(0.5)
        return self.net(x).reshape(*lead, -1)


class ConvDecoder(nn.Module):
    """feat → image mean in [-0.5, 0.5] space: Linear to the encoder's last map, then transposed convs."""

    def __init__(self, inp: int, shape: tuple[int, int, int], stages: int, config: DreamerConfig):
        super().__init__()
        height, width, channels = shape
        act, depth = activation(config), config.size.cnn_depth
        self.map = (depth * 2 ** (stages - 1), height // 2 ** stages, width // 2 ** stages)
        self.linear = nn.Linear(inp, self.map[0] * self.map[1] * self.map[2])
        mods, ch = [], self.map[0]
        for i in reversed(range(stages)):
            last = i == 0
            out = channels if last else depth * 2 ** (i - 1)
            mods.append(nn.ConvTranspose2d(ch, out, 4, 2, 1, bias=last or not config.norm))
            if not last:
                if config.norm:
                    mods.append(_ChannelNorm(out))
                mods.append(act())
            ch = out
        self.net = nn.Sequential(*mods)
        self.shape = (height, width, channels)

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        lead = feat.shape[:-1]
        x = self.linear(feat.reshape(-1, feat.shape[-1])).reshape(-1, *self.map)
        return self.net(x).permute(0, 2, 3, 1).reshape(*lead, *self.shape)
