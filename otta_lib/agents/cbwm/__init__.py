"""Concept Bottleneck World Models (thesis ch. 7): the CEM layer as Dreamer's latent bottleneck (:mod:`.cem`) and
how the Dreamer family builds the agents ``bwm``, ``bwm-o`` and ``cbwm`` from it (:mod:`.seams`). The tasks and
their concept labels are NovGrid's (:mod:`otta_lib.novgrid.concepts`)."""

from otta_lib.agents.cbwm.cem import (CEM_TRAIN_INTERVENTION, VARIANTS, CEMConfig, ConceptEmbeddingBottleneck,
                                      cem_factory, check_labels, orthogonality)

__all__ = ["CEM_TRAIN_INTERVENTION", "VARIANTS", "CEMConfig", "ConceptEmbeddingBottleneck", "cem_factory",
           "check_labels", "orthogonality"]
