"""The numerical pieces of Dreamer, each a pure function or a tiny stateful normaliser.

symlog / symexp and two-hot (V3 §2 "Symlog predictions", eqs. 9-10); categorical latents with unimix and
straight-through sampling (V2 §2.1, V3 App. C "unimix"); KL balancing with free bits (V2 eq. 2, V3 eq. 5);
λ-returns (V3 eq. 7, thesis eq. dreamer:tdlambda); percentile return normalisation (V3 eq. 11).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def symlog(x: torch.Tensor) -> torch.Tensor:
    """sign(x) ln(|x| + 1) (V3 eq. 9)."""
    return torch.sign(x) * torch.log1p(torch.abs(x))


def symexp(x: torch.Tensor) -> torch.Tensor:
    """sign(x) (exp(|x|) - 1), the inverse of :func:`symlog` (V3 eq. 9)."""
    return torch.sign(x) * torch.expm1(torch.abs(x))


class TwoHot:
    """Two-hot encoding over ``bins`` equally spaced bins in symlog space on [low, high] (V3 eq. 10: 255, ±20).

    A scalar y becomes weights on the two bins around symlog(y), proportional to closeness; the prediction is
    symexp of the softmax-weighted bin average. The loss is the cross-entropy to the two-hot target.
    """

    def __init__(self, bins: int = 255, low: float = -20.0, high: float = 20.0):
        self.bins = torch.linspace(low, high, bins)
        self.n = bins

    def encode(self, y: torch.Tensor) -> torch.Tensor:
        x = symlog(y).clamp(self.bins[0], self.bins[-1])
        above = torch.bucketize(x, self.bins).clamp(1, self.n - 1)   # first bin >= x
        below = above - 1
        lo, hi = self.bins[below], self.bins[above]
        w_hi = (x - lo) / (hi - lo)
        target = torch.zeros(*x.shape, self.n, dtype=x.dtype)
        target.scatter_(-1, below.unsqueeze(-1), (1.0 - w_hi).unsqueeze(-1))
        target.scatter_add_(-1, above.unsqueeze(-1), w_hi.unsqueeze(-1))
        return target

    def mean(self, logits: torch.Tensor) -> torch.Tensor:
        return symexp(torch.softmax(logits, -1) @ self.bins)

    def nll(self, logits: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return -(self.encode(y.detach()) * torch.log_softmax(logits, -1)).sum(-1)


def unimix_logprobs(logits: torch.Tensor, unimix: float) -> torch.Tensor:
    """Log of (1 - u) softmax(logits) + u / K over the last axis (V3 App. C: u = 1%, so every p ≥ u / K)."""
    if unimix <= 0.0:
        return torch.log_softmax(logits, -1)
    probs = torch.softmax(logits, -1) * (1.0 - unimix) + unimix / logits.shape[-1]
    return torch.log(probs)


def sample_onehot(logprobs: torch.Tensor, generator: torch.Generator | None,
                  straight_through: bool = True) -> torch.Tensor:
    """A one-hot sample per row (inverse CDF); with ``straight_through`` gradients flow as through the probs
    (V2 §2.1, Bengio et al. 2013: sample + probs - sg(probs))."""
    return sample_onehot_index(logprobs, generator, straight_through)[0]


def sample_onehot_index(logprobs: torch.Tensor, generator: torch.Generator | None,
                        straight_through: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`sample_onehot` and the sampled class of each row, (..., 1) int64.

    Sampling is by inverse CDF: one uniform per row, found by binary search in the running sum of the probs,
    class ``k`` owning ``[c_{k-1}, c_k)`` so that a class of probability 0 is never drawn. Gumbel-max (one
    uniform and two logs per class, then an argmax) draws from the same distribution at about 4x the cost at
    32 x 32 latents, where sampling was a tenth of an update.

    Where no graph is recorded (acting, REINFORCE imagination) the straight-through term is skipped: its value
    is zero, it would only cost three passes over the probabilities (and round the one to 1 ± 1 ulp).
    """
    classes = logprobs.shape[-1]
    cumulative = logprobs.detach().exp().cumsum(-1)
    uniform = torch.rand((*logprobs.shape[:-1], 1), generator=generator) * cumulative[..., -1:]
    index = torch.searchsorted(cumulative, uniform, right=True).clamp_(max=classes - 1)
    onehot = torch.zeros_like(logprobs).scatter_(-1, index, 1.0)
    if not straight_through or not (torch.is_grad_enabled() and logprobs.requires_grad):
        return onehot, index
    probs = logprobs.exp()
    return onehot + probs - probs.detach(), index


def categorical_kl(logp: torch.Tensor, logq: torch.Tensor) -> torch.Tensor:
    """KL(p || q) summed over the class axis and the latent axis: (..., S, K) -> (...)."""
    return (logp.exp() * (logp - logq)).sum((-1, -2))


def kl_loss(post_logp: torch.Tensor, prior_logp: torch.Tensor, dyn_scale: float, rep_scale: float,
            free_bits: float, mode: str = "step") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Balanced KL with free bits, per step (V3 eq. 5; V2 eq. 2 with dyn = αβ, rep = (1-α)β).

    dyn = KL(sg(post) || prior) trains the prior; rep = KL(post || sg(prior)) trains the representation.
    ``mode="step"`` (V3) clips each step's term below at ``free_bits`` nats; ``mode="mean"`` (V2's free_avg)
    clips the batch mean, returned broadcast per step. Returns (loss per step, raw dyn KL, raw rep KL).
    """
    dyn = categorical_kl(post_logp.detach(), prior_logp)
    rep = categorical_kl(post_logp, prior_logp.detach())
    if mode == "step":
        dyn_c, rep_c = dyn.clamp(min=free_bits), rep.clamp(min=free_bits)
    else:
        # Clip the mean but keep per-step resolution (for selector feedback): once the mean is below the
        # threshold the term is constant and carries no gradient, exactly as max(mean, free).
        dyn_c = dyn if dyn.mean() >= free_bits else dyn.detach() * 0 + free_bits
        rep_c = rep if rep.mean() >= free_bits else rep.detach() * 0 + free_bits
    return dyn_scale * dyn_c + rep_scale * rep_c, dyn, rep


def lambda_returns(rewards: torch.Tensor, values: torch.Tensor, discounts: torch.Tensor,
                   lam: float) -> torch.Tensor:
    """λ-returns over a horizon (thesis eq. dreamer:tdlambda, V3 eq. 7).

    ``rewards[t]``, ``discounts[t]`` (= γ·continue) belong to the transition t → t+1, shape (H, N); ``values``
    has H + 1 rows, v(s_0..s_H). R_t = r_t + d_t ((1 - λ) v_{t+1} + λ R_{t+1}), bootstrapped with R_H = v_H.
    """
    horizon = rewards.shape[0]
    out = []
    last = values[-1]
    interim = rewards + discounts * (1.0 - lam) * values[1:]
    for t in reversed(range(horizon)):
        last = interim[t] + discounts[t] * lam * last
        out.append(last)
    return torch.stack(out[::-1])


class ReturnNormalizer:
    """S = EMA(Per_high(R) - Per_low(R)); returns are divided by max(limit, S) (V3 eq. 11: 5%/95%, 0.99, 1).

    The EMA tracks each percentile separately from 0, as the paper's implementation does; its state is two
    scalars, so early on S is below the floor and returns are not scaled up.
    """

    def __init__(self, decay: float = 0.99, limit: float = 1.0, low: float = 0.05, high: float = 0.95):
        self.decay, self.limit, self.q = decay, limit, torch.tensor([low, high])
        self.low, self.high = torch.tensor(0.0), torch.tensor(0.0)

    def update(self, returns: torch.Tensor) -> None:
        lo, hi = torch.quantile(returns.detach().flatten().float(), self.q)
        self.low = self.decay * self.low + (1 - self.decay) * lo
        self.high = self.decay * self.high + (1 - self.decay) * hi

    def scale(self) -> torch.Tensor:
        return torch.clamp(self.high - self.low, min=self.limit)

    def state_dict(self) -> dict:
        return {"low": self.low, "high": self.high}

    def load_state_dict(self, state: dict) -> None:
        self.low, self.high = state["low"], state["high"]
