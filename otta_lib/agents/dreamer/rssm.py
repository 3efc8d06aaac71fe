"""The Recurrent State-Space Model (thesis eq. "RSSM"; PlaNet, V2 §2.1, V3 §2).

    h_t = f(h_{t-1}, z_{t-1}, a_{t-1})       GRU with LayerNorm (V3 App. B; update-gate bias -1)
    z_t ~ q(z_t | h_t, x_t)                   posterior ("observation encoder model" in the thesis)
    ẑ_t ~ p(ẑ_t | h_t)                        prior ("dynamics prediction model")

z is ``stoch`` categoricals of ``classes`` classes, 1% unimix (V3) and straight-through gradients (V2). The
model state is (h, z) with z flattened one-hot; ``feat = cat(h, z)``. Episode starts inside a sequence are
handled the DreamerV3 way: a step flagged ``is_first`` resets (h, z) to the initial state and a_{t-1} to zero
before it is processed, so a replayed sequence may span an episode boundary without leaking state across it.
The initial state is V3's learned one (``h_0 = tanh(w)``, ``z_0`` the mode of p(z | h_0); ``w`` starts at zero
and is trained through the world-model loss) or V2's zeros (``DreamerConfig.initial_state``).
"""

from __future__ import annotations

import torch
from torch import nn

from otta_lib.agents.dreamer.config import DreamerConfig
from otta_lib.agents.dreamer.maths import sample_onehot, sample_onehot_index, unimix_logprobs
from otta_lib.agents.dreamer.networks import activation, mlp, onehot_linear


class NormGRUCell(nn.Module):
    """GRU cell with one Linear over [x, h] followed by LayerNorm (V2/V3); update gate biased by -1 so that
    the state is mostly kept early in training (V3 implementation detail)."""

    def __init__(self, inp: int, size: int):
        super().__init__()
        self.linear = nn.Linear(inp + size, 3 * size, bias=False)
        self.norm = nn.LayerNorm(3 * size, eps=1e-3)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        reset, cand, update = self.norm(self.linear(torch.cat([x, h], -1))).chunk(3, -1)
        reset = torch.sigmoid(reset)
        cand = torch.tanh(reset * cand)
        update = torch.sigmoid(update - 1.0)
        return update * cand + (1.0 - update) * h


class RSSM(nn.Module):
    def __init__(self, embed_dim: int, action_dim: int, config: DreamerConfig):
        super().__init__()
        size = config.size
        self.deter, self.stoch, self.classes = size.deter, size.stoch, size.classes
        self.unimix = config.unimix
        self.feat_dim = size.deter + size.stoch * size.classes
        self.img_in = mlp(size.stoch * size.classes + action_dim, size.hidden, 1, config)
        self.gru = NormGRUCell(size.hidden, size.deter)
        self.prior_net = mlp(size.deter, size.hidden, 1, config, out=size.stoch * size.classes)
        # The posterior's first layer is split into its h and embedding parts, so the embedding part of a whole
        # sequence is one matmul outside the time loop.
        self.post_h = nn.Linear(size.deter, size.hidden, bias=False)
        self.post_e = nn.Linear(embed_dim, size.hidden, bias=not config.norm)
        self.post_out = nn.Sequential(*([nn.LayerNorm(size.hidden, eps=1e-3)] if config.norm else []),
                                      activation(config)(), nn.Linear(size.hidden, size.stoch * size.classes))
        self.learned_initial = config.initial_state == "learned"
        if self.learned_initial:
            self.initial_weight = nn.Parameter(torch.zeros(size.deter))

    def initial(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The state before an episode's first step, (n, deter) and (n, stoch · classes)."""
        if not self.learned_initial:
            return torch.zeros(n, self.deter), torch.zeros(n, self.stoch * self.classes)
        h = torch.tanh(self.initial_weight).expand(n, self.deter)
        logp = self.prior(h[:1]).detach()
        z = torch.zeros_like(logp).scatter_(-1, logp.argmax(-1, keepdim=True), 1.0).flatten(-2)
        return h, z.expand(n, -1)

    def _reset(self, h, z, keep):
        """(h, z) where ``keep`` (N, 1) is 1, the initial state where it is 0 (an episode's first step)."""
        if not self.learned_initial:
            return h * keep, z * keep
        if not torch.is_grad_enabled() and bool((keep != 0).all()):
            return h, z   # acting, no episode starts: h·1 + h0·0 is h, without a prior pass per env step
        h0, z0 = self.initial(h.shape[0])
        return h * keep + h0 * (1.0 - keep), z * keep + z0 * (1.0 - keep)

    def _logp(self, logits: torch.Tensor) -> torch.Tensor:
        return unimix_logprobs(logits.reshape(*logits.shape[:-1], self.stoch, self.classes), self.unimix)

    def _sample(self, logp: torch.Tensor, generator) -> torch.Tensor:
        return sample_onehot(logp, generator).flatten(-2)

    def prior(self, h: torch.Tensor) -> torch.Tensor:
        """Log-probabilities (.., S, K) of p(z | h)."""
        return self._logp(self.prior_net(h))

    def img_step(self, h, z, action, generator=None):
        """One step of imagination: (h, z, a) → (h', ẑ' ~ prior)."""
        h = self.gru(self.img_in(torch.cat([z, action], -1)), h)
        return h, self._sample(self.prior(h), generator)

    def img_step_indexed(self, h, z, z_index, action, generator=None):
        """:meth:`img_step` for a z whose one-hot columns ``z_index`` are known (:func:`onehot_index`): the
        input layer sums z's weight columns instead of a dense matmul; returns (h', ẑ', ẑ' index)."""
        x = self.img_in[1:](onehot_linear(self.img_in[0], action, z, z_index, onehot_first=True))
        h = self.gru(x, h)
        z, k = sample_onehot_index(self.prior(h), generator)
        return h, z.flatten(-2), k.squeeze(-1) + torch.arange(self.stoch) * self.classes

    def obs_step(self, h, z, action, embed, is_first, generator=None):
        """One filtering step with reset at ``is_first`` (bool/float (N,)); returns (h, z, posterior logp)."""
        keep = (1.0 - is_first.float()).unsqueeze(-1)
        (h, z), action = self._reset(h, z, keep), action * keep
        h = self.gru(self.img_in(torch.cat([z, action], -1)), h)
        logp = self._logp(self.post_out(self.post_h(h) + self.post_e(embed)))
        return h, self._sample(logp, generator), logp

    def observe(self, embed, prev_action, is_first, generator=None, state=None):
        """Filter whole sequences (B, T, ·); returns h (B,T,D), z (B,T,S·K), post and prior logp (B,T,S,K)."""
        batch, steps = embed.shape[:2]
        h, z = self.initial(batch) if state is None else state
        keep = (1.0 - is_first.float()).unsqueeze(-1)
        e_part = self.post_e(embed)
        a_masked = prev_action * keep
        hs, zs, logps = [], [], []
        for t in range(steps):
            h, z = self._reset(h, z, keep[:, t])
            h = self.gru(self.img_in(torch.cat([z, a_masked[:, t]], -1)), h)
            logp = self._logp(self.post_out(self.post_h(h) + e_part[:, t]))
            z = self._sample(logp, generator)
            hs.append(h)
            zs.append(z)
            logps.append(logp)
        h_all, z_all, post = torch.stack(hs, 1), torch.stack(zs, 1), torch.stack(logps, 1)
        return h_all, z_all, post, self.prior(h_all)
