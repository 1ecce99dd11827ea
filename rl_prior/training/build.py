"""From a ``TrainConfig`` to the objects of one training step: the environment, the policy, the losses.

The training data is built by ``rl_prior.training.data.build_data``.
"""

from __future__ import annotations

from dataclasses import replace

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.modules import ValueOperator

from envs import PriorForecastEnv
from rl_prior import keys
from rl_prior.config import PRIORS, TrainConfig
from rl_prior.grid import RasterGrid
from rl_prior.models import ModelConfig, make_critic, make_policy
from rl_prior.objectives import MTPLoss, PriorForecastObjective, PriorPolicyGradientLoss
from rl_prior.objectives.relaxed import RELAXED_FIELDS, ReconstructionLoss, RelaxedPriorLoss, RelaxedPriorObjective
from rl_prior.rewards import PriorReward
from rl_prior.training.data import RunData, build_data

__all__ = [
    "PRIORS",
    "RunData",
    "build_critic",
    "build_data",
    "build_env",
    "build_objective",
    "build_policy",
    "model_config",
]


def _check_prior(cfg: TrainConfig) -> None:
    if cfg.objective.prior not in PRIORS:
        raise ValueError(f"objective.prior must be one of {PRIORS}, got {cfg.objective.prior!r}")


def model_config(cfg: TrainConfig, example: TensorDictBase) -> ModelConfig:
    """``cfg.model`` with the input shapes of the samples, and the reconstruction head where the objective
    needs it (``objective.prior=reconstruction`` is the one switch)."""
    _check_prior(cfg)
    history = example.get(keys.HISTORY)
    return replace(
        cfg.model,
        num_features=history.shape[-1],
        history_steps=history.shape[-2],
        raster_channels=example.get(keys.RASTER).shape[-3],
        lane_path_points=(
            example.get(keys.LANE_PATH).shape[-2]
            if keys.LANE_PATH in example.keys(True)
            else cfg.model.lane_path_points
        ),
        num_waypoints=cfg.data.samples.num_waypoints,
        waypoint_dt=cfg.data.samples.waypoint_dt,
        reconstruction=cfg.objective.prior == "reconstruction",
    )


def build_policy(cfg: TrainConfig, example: TensorDictBase) -> TensorDictModule:
    """The predictor for samples like ``example``."""
    return make_policy(model_config(cfg, example))


def build_env(cfg: TrainConfig, example: TensorDictBase, grid: RasterGrid) -> PriorForecastEnv:
    """The one-step environment of the run; its reward is ``objective.reward`` (Eq. 1 + Eq. 2)."""
    reward = PriorReward(grid=grid, config=cfg.objective.reward)
    return PriorForecastEnv(example, T=cfg.data.samples.num_waypoints, grid=grid, reward=reward)


def build_critic(cfg: TrainConfig, example: TensorDictBase) -> ValueOperator | None:
    """The learned baseline ``V(x)`` of a REINFORCE prior with ``baseline=critic``, else None."""
    o = cfg.objective
    if o.prior != "reinforce" or o.estimator.baseline != "critic":
        return None
    return make_critic(model_config(cfg, example))


def build_objective(
    cfg: TrainConfig, example: TensorDictBase, grid: RasterGrid, critic: torch.nn.Module | None = None
) -> PriorForecastObjective:
    """The losses of the run, with ``reduction="sum"``: the trainer normalises them over the global batch.

    ``critic`` is the baseline the prior loss fits and reads (``build_critic``'s, or its data-parallel wrapper:
    the trainer wraps modules before it builds the losses); built here when the run needs one and none is given.
    """
    o = cfg.objective
    _check_prior(cfg)
    mtp = MTPLoss(beta=o.beta, reduction="sum")
    prior, extra = None, []
    if o.prior == "reinforce":
        if critic is None:
            critic = build_critic(cfg, example)
        prior = PriorPolicyGradientLoss(
            o.estimator,
            gamma=o.gamma,
            critic=critic,
            logit_weight=o.prior_logit_weight,
            scale_tril_weight=o.prior_scale_tril_weight,
            reduction="sum",
        )
    elif o.prior == "relaxed":
        field_key = RELAXED_FIELDS.get(o.relaxed_field)
        if field_key is None:
            raise ValueError(f"objective.relaxed_field must be one of {tuple(RELAXED_FIELDS)}, got {o.relaxed_field!r}")
        field_loss = RelaxedPriorLoss(field_key=field_key, grid=grid)
        extra.append(RelaxedPriorObjective(field_loss, on=o.relaxed_on, gamma=o.gamma, reduction="sum"))
    elif o.prior == "reconstruction":
        extra.append(ReconstructionLoss(weight=o.reconstruction_weight, reduction="sum"))
    return PriorForecastObjective(mtp=mtp, prior=prior, extra=extra)
