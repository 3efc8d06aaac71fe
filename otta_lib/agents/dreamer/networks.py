"""Building blocks: MLPs (Linear → LayerNorm → SiLU, V3 App. B), conv encoder/decoder for pixels, MLP
encoder/decoder for vectors, and the distribution heads' output layers (zero-initialised where V3 says so)."""

from __future__ import annotations

import torch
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
