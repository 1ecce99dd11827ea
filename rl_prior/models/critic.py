"""The learned baseline ``V(x)`` of the prior estimator: the expected waypoint rewards from the actor's past."""

from __future__ import annotations

import torch
from torch import Tensor
from torchrl.modules import ValueOperator

from rl_prior import keys
from rl_prior.models.encoders import HistoryEncoder
from rl_prior.models.predictor import ModelConfig


class HistoryCritic(torch.nn.Module):
    """V(x): the expected waypoint rewards ``[B, T]`` from the actor's history alone."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.history = HistoryEncoder(config.num_features, config.width, config.history_steps)
        self.out = torch.nn.Linear(config.width, config.num_waypoints)

    def forward(self, history: Tensor, valid: Tensor) -> Tensor:
        return self.out(self.history(history, valid))


def make_critic(config: ModelConfig) -> ValueOperator:
    """The critic baseline as a TorchRL ``ValueOperator`` writing ``state_value [B, T]``."""
    return ValueOperator(HistoryCritic(config), in_keys=[keys.HISTORY, keys.HISTORY_VALID])
