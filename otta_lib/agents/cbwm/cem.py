"""The Concept Embedding Model layer (Espinosa Zarlenga et al. 2022) as Dreamer's latent bottleneck (thesis ch. 7).

On the RSSM's ``feat = cat(h, z)`` (both parts: the chapter's extension of CEM, whose concepts need the recurrent
state as well as the stochastic one), for each of k concepts::

    [c⁺_i, c⁻_i] = LeakyReLU(W_i feat + b_i)                 # concept i's context generator: 2 embeddings of size m
    p_i          = sigmoid(w_s · [c⁺_i, c⁻_i] + b_s)          # the probability generator, shared by all concepts
    ĉ_i          = p_i c⁺_i + (1 - p_i) c⁻_i                  # concept i's embedding
    r            = LeakyReLU(W_r feat + b_r)                  # the residual: what the concepts do not cover
    latent       = cat(ĉ_1, ..., ĉ_k, r)                      # (k + 1)·m, the input of decoder, reward, continue,
                                                              # actor and critic

and, per replayed step, the losses (added to the world model's; see :mod:`otta_lib.agents.dreamer.bottleneck`)::

    concept = β_con  · mean_i BCE(p_i, y_i)                          # y: the step's 0/1 concept labels
    orth    = β_orth · mean_i |cos(ĉ_i, r)|                          # cosine over the embedding axis (size m)

The orthogonality loss (the thesis's L_orth, Ranasinghe et al. 2021) pushes each concept's embedding away from the
residual's *for the same sample*. The author's code normalised the embeddings over the batch axis instead, which
measures whether a concept's embedding coordinates vary with the residual's across the batch -- a different
quantity that is not zero for orthogonal embeddings; ``tests/test_cbwm.py`` pins the per-sample axis.

Variants (:data:`VARIANTS`): ``bwm`` (the layer, neither loss), ``bwm-o`` (orthogonality only -- missing from the
author's code), ``cbwm`` (both). DreamerV3 itself is the identity bottleneck. All three build the same
parameters from the same seed, so at equal seeds they start from the same network and differ only in their
losses.

Interventions. In ``"act"`` mode (acting and decoding), ``context.interventions`` ``{i: v}`` sets p_i to v before
the mixture, so the downstream heads see concept i forced on (1) or off (0). In training, CEM's randomised
intervention (its default probability 0.25, ``train_intervention``) replaces each p_i, per step, by the true label
with that probability, so that the heads learn to use a concept's embedding when it is right: ``cbwm`` only (the
other variants' concepts have no labels to be right about). It draws from the layer's own generator, seeded from
the network-initialisation stream and saved in the layer's ``state_dict`` (so a checkpoint resumes it exactly).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from otta_lib.agents.dreamer.bottleneck import Bottleneck, BottleneckContext

VARIANTS = ("bwm", "bwm-o", "cbwm")
#: CEM's default probability of a training-time intervention (Espinosa Zarlenga et al. 2022, "RandInt").
CEM_TRAIN_INTERVENTION = 0.25
LABEL_FIELD = "concepts"


@dataclass(frozen=True)
class CEMConfig:
    """The bottleneck's settings: ``concepts`` k, ``embed`` m, the ``variant``, the loss weights and the
    training-time intervention probability (0: none; CEM's default is :data:`CEM_TRAIN_INTERVENTION`)."""

    concepts: int
    embed: int = 16
    variant: str = "cbwm"
    beta_con: float = 1.0
    beta_orth: float = 1.0
    train_intervention: float = 0.0
    leaky_slope: float = 0.01   # torch's LeakyReLU default

    def __post_init__(self):
        def bad(name, allowed):
            raise ValueError(f"CEMConfig.{name} = {getattr(self, name)!r} is not allowed; {allowed}")

        for name in ("concepts", "embed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                bad(name, "it must be a positive int")
        if self.variant not in VARIANTS:
            bad("variant", f"choose one of {VARIANTS}")
        for name in ("beta_con", "beta_orth", "leaky_slope"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
                bad(name, "it must be a number >= 0")
        p = self.train_intervention
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= p <= 1.0:
            bad("train_intervention", "it must be a probability in [0, 1]")
        if p > 0 and self.variant != "cbwm":
            bad("train_intervention", f"only 'cbwm' intervenes in training (its concepts have labels), not "
                                      f"{self.variant!r}; set it to 0")

    @property
    def out_dim(self) -> int:
        return (self.concepts + 1) * self.embed

    @property
    def uses_concept_loss(self) -> bool:
        return self.variant == "cbwm"

    @property
    def uses_orth_loss(self) -> bool:
        return self.variant in ("bwm-o", "cbwm")


def orthogonality(concept_embeddings: torch.Tensor, residual: torch.Tensor) -> torch.Tensor:
    """Mean over concepts of |cos(ĉ_i, r)|, per sample: ``(..., k, m)`` and ``(..., m)`` -> ``(...)``.

    The cosine is taken over the embedding axis (the last, m): 0 when every concept embedding is orthogonal to
    the sample's residual, 1 when each is parallel (or anti-parallel) to it."""
    cos = F.cosine_similarity(concept_embeddings, residual.unsqueeze(-2).expand_as(concept_embeddings), dim=-1,
                              eps=1e-8)
    return cos.abs().mean(-1)


def check_labels(labels: torch.Tensor, concepts: int) -> torch.Tensor:
    """The batch's concept labels as floats, after checking their count and that each is 0 or 1."""
    if labels.shape[-1] != concepts:
        raise ValueError(f"the concept labels have {labels.shape[-1]} concepts per step (shape "
                         f"{tuple(labels.shape)}), the bottleneck was built for {concepts}")
    labels = labels.float()
    bad = (labels != 0) & (labels != 1)
    if bool(bad.any()):
        raise ValueError(f"concept labels must be 0 or 1, got {sorted(set(labels[bad].tolist()))[:5]} "
                         f"(concept {int(bad.nonzero()[0, -1])} and maybe others)")
    return labels


class ConceptEmbeddingBottleneck(Bottleneck):
    """The CEM layer between ``feat`` and its consumers (module docstring). Contract of
    :class:`~otta_lib.agents.dreamer.bottleneck.Bottleneck`; ``concepts`` = k, ``out_dim`` = (k + 1)·m.

    In ``"train"`` mode ``cbwm`` needs ``context.fields["concepts"]`` ((B, T, k), 0/1) and returns per-step aux
    losses ``"concept"`` and ``"orth"`` (already weighted); ``bwm-o`` returns ``"orth"``; ``bwm`` none. In the
    other modes no loss is computed. :meth:`probabilities` gives the concept probabilities alone.
    """

    def __init__(self, feat_dim: int, config: CEMConfig):
        super().__init__()
        if not isinstance(config, CEMConfig):
            raise TypeError(f"config must be a CEMConfig, got {type(config).__name__}")
        k, m = config.concepts, config.embed
        self.config, self.concepts, self.out_dim = config, k, config.out_dim
        # The k context generators as one Linear: row block i is concept i's W_i (k separate Linear layers,
        # computed in one matrix product).
        self.context = nn.Linear(feat_dim, k * 2 * m)
        self.prob = nn.Linear(2 * m, 1)            # shared by every concept
        self.residual = nn.Linear(feat_dim, m)
        # The layer's own stream for training-time interventions, seeded from the (agent-seeded) initialisation
        # stream whatever the variant, so that every variant draws the same initial parameters at one seed.
        self.gen = torch.Generator().manual_seed(int(torch.randint(0, 2**62, ())))

    def _embeddings(self, feat):
        k, m, slope = self.config.concepts, self.config.embed, self.config.leaky_slope
        both = F.leaky_relu(self.context(feat), slope).unflatten(-1, (k, 2 * m))      # (..., k, 2m)
        logits = self.prob(both).squeeze(-1)                                          # (..., k)
        return both, logits

    def probabilities(self, feat: torch.Tensor) -> torch.Tensor:
        """p_i for every concept, ``(..., k)``."""
        return torch.sigmoid(self._embeddings(feat)[1])

    def forward(self, feat: torch.Tensor, context: BottleneckContext) -> tuple[torch.Tensor, dict]:
        c, m = self.config, self.config.embed
        both, logits = self._embeddings(feat)
        probs = torch.sigmoid(logits)
        labels = None
        if context.mode == "train" and c.uses_concept_loss:
            if LABEL_FIELD not in context.fields:
                raise ValueError(f"the cbwm bottleneck learns from the batch's {LABEL_FIELD!r} labels, which it was "
                                 f"not given (fields: {sorted(context.fields)}); the env must put them in "
                                 f"info[{LABEL_FIELD!r}] and the agent store them (info_fields)")
            labels = check_labels(context.fields[LABEL_FIELD], c.concepts)
        mixing = probs
        if labels is not None and c.train_intervention > 0:
            # CEM's randomised intervention: the true label replaces p_i, independently per concept and step.
            forced = torch.rand(probs.shape, generator=self.gen) < c.train_intervention
            mixing = torch.where(forced, labels, probs)
        if context.mode == "act" and context.interventions:
            mixing = probs.clone()
            for index, value in context.interventions.items():
                mixing[..., index] = value
        active, inactive = both[..., :m], both[..., m:]
        embeddings = mixing.unsqueeze(-1) * active + (1.0 - mixing.unsqueeze(-1)) * inactive    # (..., k, m)
        residual = F.leaky_relu(self.residual(feat), c.leaky_slope)                            # (..., m)
        latent = torch.cat([embeddings.flatten(-2), residual], -1)
        aux = {}
        if context.mode == "train":
            if labels is not None:
                # BCE on the logits (the numerically stable form of BCE(sigmoid(logits), labels))
                bce = F.binary_cross_entropy_with_logits(logits, labels, reduction="none")
                aux["concept"] = c.beta_con * bce.mean(-1)
            if c.uses_orth_loss:
                aux["orth"] = c.beta_orth * orthogonality(embeddings, residual)
        return latent, aux

    # The intervention stream travels with the parameters (the agent's checkpoint saves wm.state_dict()).
    def get_extra_state(self):
        return {"gen": self.gen.get_state()}

    def set_extra_state(self, state):
        self.gen.set_state(state["gen"])


def cem_factory(config: CEMConfig):
    """The ``bottleneck`` argument of :class:`~otta_lib.agents.dreamer.agent.DreamerAgent`: ``feat_dim ->``
    a :class:`ConceptEmbeddingBottleneck` of ``config``."""
    if not isinstance(config, CEMConfig):
        raise TypeError(f"config must be a CEMConfig, got {type(config).__name__}")
    return _Factory(config)


@dataclass(frozen=True)
class _Factory:
    """Picklable (a checkpoint pickles the venv, not this, but a spawned worker may need it)."""

    config: CEMConfig

    def __call__(self, feat_dim: int) -> ConceptEmbeddingBottleneck:
        return ConceptEmbeddingBottleneck(feat_dim, self.config)
