"""What chapter 7 reads off a world model's bottleneck on a fixed probe set: each concept's embedding per step,
its probability, and (for the figure of embedding change, Fig. 7.4) the per-concept cosine distance between the
mean embeddings of two models.

A probe is a dict of (B, T, ...) arrays as a replay batch has them (``obs``, ``action`` one-hot, ``is_first``,
``concepts``). The posterior is filtered with a generator of a fixed seed, so a model's snapshot is reproducible.
"""

from __future__ import annotations

import numpy as np
import torch

from otta_lib.agents.dreamer.bottleneck import ACT


@torch.no_grad()
def probe_latents(agent, probe: dict, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """The bottleneck's input ``feat = cat(h, z)`` and its output latent for every probe step, ``(N, ·)`` each
    (N = B·T), filtered through the agent's encoder and RSSM with a generator seeded by ``seed``."""
    wm = agent.wm
    obs = agent._obs_tensor(probe["obs"])
    embed = wm.encoder(obs)
    h, z, _, _ = wm.rssm.observe(embed, torch.as_tensor(probe["action"], dtype=torch.float32),
                                 torch.as_tensor(probe["is_first"]), torch.Generator().manual_seed(seed))
    feat = torch.cat([h, z], -1)
    latent, _ = wm.bottleneck(feat, ACT)
    return feat.flatten(0, 1), latent.flatten(0, 1)


@torch.no_grad()
def concept_snapshot(agent, probe: dict, seed: int = 0) -> dict[str, np.ndarray]:
    """Per-concept statistics of the agent's bottleneck on ``probe`` (what the cosine distance between models
    before and after adaptation is computed from):

    - ``mean_embedding`` (k, m): concept i's embedding ĉ_i averaged over every probe step;
    - ``mean_embedding_on`` / ``mean_embedding_off`` (k, m): averaged over the steps where concept i's label is 1 /
      0 (zeros where there is none; ``count_on`` (k,) says how many);
    - ``mean_probability`` (k,): p_i averaged over the probe; ``accuracy`` (k,): (p_i > 0.5) against the label;
    - ``mean_latent`` (d,): the whole latent averaged (also for the identity bottleneck, which has no concepts:
      then k = 0 and the per-concept arrays are empty).
    """
    feat, latent = probe_latents(agent, probe, seed)
    out = {"mean_latent": latent.mean(0).numpy()}
    bottleneck = agent.wm.bottleneck
    k = int(getattr(bottleneck, "concepts", 0) or 0)
    if not k:
        empty = np.zeros((0, 0), np.float32)
        return {**out, "mean_embedding": empty, "mean_embedding_on": empty, "mean_embedding_off": empty,
                "count_on": np.zeros(0, np.int64), "mean_probability": np.zeros(0, np.float32),
                "accuracy": np.zeros(0, np.float32)}
    m = bottleneck.config.embed
    embeddings = latent[:, :k * m].unflatten(-1, (k, m))                        # (N, k, m)
    probs = bottleneck.probabilities(feat)                                      # (N, k)
    labels = torch.as_tensor(probe["concepts"], dtype=torch.float32).flatten(0, 1)
    on = labels.unsqueeze(-1)                                                   # (N, k, 1)
    count_on = labels.sum(0)
    count_off = labels.shape[0] - count_on
    mean_on = (embeddings * on).sum(0) / count_on.clamp(min=1).unsqueeze(-1)
    mean_off = (embeddings * (1 - on)).sum(0) / count_off.clamp(min=1).unsqueeze(-1)
    return {**out, "mean_embedding": embeddings.mean(0).numpy(), "mean_embedding_on": mean_on.numpy(),
            "mean_embedding_off": mean_off.numpy(), "count_on": count_on.numpy().astype(np.int64),
            "mean_probability": probs.mean(0).numpy(),
            "accuracy": ((probs > 0.5).float() == labels).float().mean(0).numpy()}


def cosine_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """1 - cos(a_i, b_i) per concept for two ``(k, m)`` arrays of mean embeddings (e.g. ``mean_embedding`` of the
    models before and after adaptation): 0 for an unchanged direction, up to 2 for an opposite one. A zero
    embedding has distance 1 from anything (no direction to keep)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape or a.ndim != 2:
        raise ValueError(f"cosine_distance takes two (k, m) arrays of the same shape, got {a.shape} and {b.shape}")
    norms = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)
    cos = np.where(norms > 0, (a * b).sum(1) / np.where(norms > 0, norms, 1.0), 0.0)
    return 1.0 - cos
