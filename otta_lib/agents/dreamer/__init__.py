"""DreamerV3 (Hafner et al. 2023) in PyTorch, with DreamerV2 (Hafner et al. 2021) as a configuration.

Modules, one idea each: :mod:`.config` (presets, validation), :mod:`.maths` (symlog, two-hot, unimix, KL,
λ-returns, return normalisation), :mod:`.networks`, :mod:`.rssm`, :mod:`.replay` (selector seam),
:mod:`.bottleneck` (latent seam), :mod:`.behaviour` (imagined batch and split seam), :mod:`.agent`.
"""

from otta_lib.agents.dreamer.agent import DreamerAgent
from otta_lib.agents.dreamer.behaviour import BehaviourSplit, ImaginedBatch
from otta_lib.agents.dreamer.bottleneck import Bottleneck, BottleneckContext, IdentityBottleneck
from otta_lib.agents.dreamer.config import DreamerConfig, ModelSize
from otta_lib.agents.dreamer.replay import Draw, MixtureSelector, SequenceReplay, Selector, UniformSelector, ValidStarts

__all__ = ["DreamerAgent", "DreamerConfig", "ModelSize", "Selector", "UniformSelector", "SequenceReplay",
           "ValidStarts", "Draw", "MixtureSelector", "Bottleneck", "BottleneckContext", "IdentityBottleneck",
           "ImaginedBatch", "BehaviourSplit"]
