"""Losses: the supervised MTP loss, the REINFORCE prior loss, and their combination."""

from rl_prior.objectives.combined import PriorForecastObjective, total_loss
from rl_prior.objectives.mtp import MTPLoss, closest_mode, symmetric_loss
from rl_prior.objectives.prior_pg import (
    BASELINES,
    ESTIMATORS,
    EstimatorConfig,
    PriorPolicyGradientLoss,
    policy_gradient_surrogate,
    sample_baseline,
)

__all__ = [
    "BASELINES",
    "ESTIMATORS",
    "EstimatorConfig",
    "MTPLoss",
    "PriorForecastObjective",
    "PriorPolicyGradientLoss",
    "closest_mode",
    "policy_gradient_surrogate",
    "sample_baseline",
    "symmetric_loss",
    "total_loss",
]
