"""Losses over tensordicts: the supervised MTP loss, the REINFORCE prior loss, the ablations' relaxed priors,
and their combination. None of them steps an environment or draws the policy's samples: the training loop
does (``rl_prior.training.loop``)."""

from rl_prior.objectives.combined import PriorForecastObjective, total_loss
from rl_prior.objectives.estimators import (
    ESTIMATOR_BASELINES,
    ESTIMATORS,
    EstimatorConfig,
    policy_gradient_surrogate,
    sample_baseline,
    stratified_modes,
)
from rl_prior.objectives.mtp import MTPLoss, closest_mode, symmetric_loss
from rl_prior.objectives.prior_pg import PriorPolicyGradientLoss
from rl_prior.objectives.variance import split_half_variance

__all__ = [
    "ESTIMATOR_BASELINES",
    "ESTIMATORS",
    "EstimatorConfig",
    "MTPLoss",
    "PriorForecastObjective",
    "PriorPolicyGradientLoss",
    "closest_mode",
    "policy_gradient_surrogate",
    "sample_baseline",
    "split_half_variance",
    "stratified_modes",
    "symmetric_loss",
    "total_loss",
]
