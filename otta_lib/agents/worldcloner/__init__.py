"""WorldCloner (Chapter 6): the interval-based rule model, the novelty detector and imagination over the model."""

from otta_lib.agents.worldcloner.rules import (
    EffectDistribution,
    RuleModel,
    UpdateCase,
    categorical_features,
    novgrid_value_name,
)

__all__ = ["EffectDistribution", "RuleModel", "UpdateCase", "categorical_features", "novgrid_value_name"]
