"""How the Dreamer family builds chapter 7's agents ``bwm``, ``bwm-o`` and ``cbwm`` (DreamerV3 itself is
``dreamerv3``): each is DreamerV3 with the CEM bottleneck of :mod:`.cem` in its variant, the env's concept labels
(:class:`~otta_lib.novgrid.concepts.ConceptLabels`) in ``info["concepts"]`` and kept in the replay.

Options (``agent_kwargs``, with their defaults in :data:`OPTIONS`): ``cbwm_embed`` (m), ``cbwm_beta_con``,
``cbwm_beta_orth``, ``cbwm_train_intervention`` (0: none; CEM's default is 0.25, ``cbwm`` only) and
``cbwm_concepts`` (a list of concept names; ``None``: all of :data:`~otta_lib.novgrid.concepts.CONCEPT_NAMES`).
All three variants take the labels, so that k -- and with it the latent's width -- is the task's, whatever the
losses: BWM and BWM+O have the same architecture as CBWM and start from the same parameters at one seed.
"""

from __future__ import annotations

import numpy as np

OPTIONS = {"cbwm_embed": 16, "cbwm_beta_con": 1.0, "cbwm_beta_orth": 1.0, "cbwm_train_intervention": 0.0,
           "cbwm_concepts": None}


def concept_names(spec, options) -> tuple[str, ...]:
    """The run's concepts; a task without concept labels (dm_control) is an error naming what is allowed."""
    from otta_lib.novgrid.concepts import CONCEPT_NAMES, check_concept_names

    if spec.is_control:
        raise ValueError(f"{spec.agent} learns concepts from NovGrid's symbolic state; {spec.novelty} is a "
                         f"dm_control task, which has no concept labels (allowed: any NovGrid task)")
    names = options["cbwm_concepts"]
    return check_concept_names(CONCEPT_NAMES if names is None else names)


def seams(spec, config, options, *, variant: str) -> dict:
    """The CEM bottleneck of ``variant`` and the ``"concepts"`` info field of the run's k concepts."""
    from otta_lib.agents.cbwm.cem import CEMConfig, cem_factory

    k = len(concept_names(spec, options))
    cem = CEMConfig(concepts=k, embed=options["cbwm_embed"], variant=variant, beta_con=options["cbwm_beta_con"],
                    beta_orth=options["cbwm_beta_orth"], train_intervention=options["cbwm_train_intervention"])
    return {"bottleneck": cem_factory(cem), "info_fields": {"concepts": ((k,), np.float32)}}


def env_wrappers(spec, options) -> tuple:
    """The wrapper that puts the run's concept labels in every reset's and step's info."""
    import functools

    from otta_lib.novgrid.concepts import ConceptLabels

    return (functools.partial(ConceptLabels, names=concept_names(spec, options)),)
