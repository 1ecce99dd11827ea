"""The paper's ablation baselines for the prior: differentiable relaxations and the reconstruction head.

- ``RelaxedPriorObjective``: a distance field of the reachable lanes (distance to the nearest reachable
  centerline, or to the reachable surface when outside it) sampled at waypoints, minimised either on the
  distribution's mean ("Mean") or on reparameterised samples ("Reparam"), gradients through the samples.
- ``ReconstructionLoss``: a per-pixel cross-entropy of an auxiliary head reconstructing the reachable-lanes
  mask ("Reconstruction"), which only shapes the features.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives import LossModule

from rl_prior import keys
from rl_prior.distributions import TrajectoryMixture

FieldLoss = Callable[[Tensor, TensorDictBase], Tensor]
"""``(waypoints [..., B, T, 2], sample [B]) -> per-waypoint loss [..., B, T]``, e.g. ``RelaxedPriorLoss``."""


def _reduce_actors(per_actor: Tensor, reduction: str) -> Tensor:
    if reduction == "mean":
        return per_actor.mean()
    if reduction == "sum":
        return per_actor.sum()
    raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")


class RelaxedPriorObjective(LossModule):
    """``gamma * E[sum_t d(y_t)]`` for a distance field ``d``, on the mean or on ``num_samples`` rsamples."""

    @dataclass
    class _AcceptedKeys:
        logits: NestedKey = keys.LOGITS
        loc: NestedKey = keys.LOC
        scale_tril: NestedKey = keys.SCALE_TRIL

    default_keys = _AcceptedKeys

    def __init__(
        self, field_loss: FieldLoss, *, on: str = "reparam", num_samples: int = 16, gamma: float = 0.1
    ) -> None:
        super().__init__()
        if on not in ("mean", "reparam"):
            raise ValueError(f"RelaxedPriorObjective: on must be 'mean' or 'reparam', got {on!r}")
        self.field_loss, self.on, self.num_samples, self.gamma = field_loss, on, num_samples, float(gamma)
        self.reduction = "mean"

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k = self.tensor_keys
        dist = TrajectoryMixture(tensordict.get(k.logits), tensordict.get(k.loc), tensordict.get(k.scale_tril))
        if self.on == "mean":
            per_actor = self.field_loss(dist.mean, tensordict).sum(-1)
        else:
            per_actor = self.field_loss(dist.rsample((self.num_samples,)), tensordict).sum(-1).mean(0)
        loss = self.gamma * _reduce_actors(per_actor, self.reduction)
        return TensorDict({"loss_relaxed": loss, "relaxed_distance": per_actor.mean().detach()}, batch_size=[])


class ReconstructionLoss(LossModule):
    """``weight * BCE(head logits, reachable mask max-pooled to the head's resolution)`` per pixel."""

    def __init__(self, logits_key: NestedKey, weight: float = 1.0) -> None:
        super().__init__()
        self.logits_key, self.weight = logits_key, float(weight)
        self.reduction = "mean"

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        logits = tensordict.get(self.logits_key)  # [B, X', Y']
        mask = tensordict.get(keys.REACHABLE_MASK).float()[:, None]
        target = F.adaptive_max_pool2d(mask, logits.shape[-2:])[:, 0]
        per_actor = F.binary_cross_entropy_with_logits(logits, target, reduction="none").mean((-2, -1))
        loss = self.weight * _reduce_actors(per_actor, self.reduction)
        return TensorDict({"loss_reconstruction": loss}, batch_size=[])
