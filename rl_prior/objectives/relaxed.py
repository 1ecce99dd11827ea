"""The paper's ablation baselines for the prior, in one module: differentiable relaxations of the
reachable-lanes prior and the reconstruction head.

- ``sample_field`` / ``RelaxedPriorLoss``: a distance field of the reachable lanes (distance to the nearest
  reachable centerline, or to the reachable surface when outside it) sampled bilinearly at waypoints,
  differentiable in the waypoints.
- ``RelaxedPriorObjective``: that per-waypoint loss minimised either on the distribution's mean ("Mean") or
  on reparameterised samples ("Reparam"), gradients through the samples; the samples are the training loop's
  (the same draw as REINFORCE's), read from the ``[S, B]`` tensordict: the loss draws none.
- ``ReconstructionLoss``: a per-pixel cross-entropy of an auxiliary head reconstructing the reachable-lanes
  mask ("Reconstruction"), which only shapes the features.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives import LossModule

from rl_prior import keys
from rl_prior.constants import PAPER_GAMMA
from rl_prior.distributions import TrajectoryMixture
from rl_prior.grid import RasterGrid
from rl_prior.objectives.reduction import Reduction, denominator, reduce_actors
from rl_prior.rewards import ground_truth_inside

FieldLoss = Callable[[Tensor, TensorDictBase], Tensor]
"""``(waypoints [..., B, T, 2], sample [B]) -> per-waypoint loss [..., B, T]``, e.g. ``RelaxedPriorLoss``."""

RELAXED_FIELDS: dict[str, tuple[str, str]] = {
    "reachable": keys.REACHABLE_DISTANCE,
    "centerline": keys.CENTERLINE_DISTANCE,
}
"""The relaxations by name (``objective.relaxed_field``): the distance field each samples."""
RELAXED_ON: tuple[str, ...] = ("mean", "reparam")
"""What a relaxation is applied to (``objective.relaxed_on``): the mixture mean, or reparameterised samples."""


def sample_field(field_: Tensor, points: Tensor, grid: RasterGrid) -> Tensor:
    """Bilinear sample of per-actor fields ``[B, X, Y]`` at actor-frame ``points [..., B, T, 2]`` ->
    ``[..., B, T]``, differentiable in ``points`` (``grid_sample``; outside the extent the border value).

    Pixel ``(i, j)`` holds the value at its centre, matching ``grid_sample(align_corners=False)`` with the
    normalised coordinate -1 at the grid's lower edge and +1 at its upper edge.
    """
    b, nx, ny = field_.shape
    if tuple(field_.shape[-2:]) != grid.shape or points.shape[-1] != 2 or points.shape[-3] != b:
        raise ValueError(
            f"sample_field: field must be [B, {grid.shape[0]}, {grid.shape[1]}] and points [..., B, T, 2], "
            f"got {tuple(field_.shape)} and {tuple(points.shape)}"
        )
    lead, t = points.shape[:-3], points.shape[-2]
    n_lead = lead.numel()
    p = points.reshape(n_lead, b, t, 2).permute(1, 0, 2, 3).reshape(b, n_lead * t, 1, 2)
    gx = 2.0 * (p[..., 1] - grid.y_min) / (grid.y_max - grid.y_min) - 1.0  # width axis: y (columns)
    gy = 2.0 * (p[..., 0] - grid.x_min) / (grid.x_max - grid.x_min) - 1.0  # height axis: x (rows)
    g = torch.stack([gx, gy], -1)  # in the points' dtype: fields may be stored as float16
    values = F.grid_sample(field_[:, None].to(g.dtype), g, mode="bilinear", padding_mode="border", align_corners=False)
    return values.reshape(b, n_lead, t).permute(1, 0, 2).reshape(*lead, b, t)


@dataclass
class RelaxedPriorLoss:
    """A differentiable relaxation of the reachable-lanes prior, per waypoint (paper, "Differentiable
    relaxations"): the distance field ``field_key`` sampled at the waypoints, a loss to minimise.

    ``keys.CENTERLINE_DISTANCE``: distance to the nearest centerline of any reachable lane.
    ``keys.REACHABLE_DISTANCE``: distance to the reachable lanes when outside them, zero inside.
    As Eq. 1, it applies only where the ground-truth waypoint is inside the reachable lanes (``gated``).
    """

    field_key: tuple[str, str] = keys.REACHABLE_DISTANCE
    grid: RasterGrid = field(default_factory=RasterGrid)
    gated: bool = True

    def __call__(self, waypoints: Tensor, sample: TensorDictBase) -> Tensor:
        distance = sample_field(sample.get(self.field_key), waypoints, self.grid)
        if not self.gated:
            return distance
        gt_inside, _ = ground_truth_inside(sample, sample.get(keys.REACHABLE_MASK), self.grid)
        return distance * gt_inside.to(distance.dtype)


class RelaxedPriorObjective(LossModule):
    """``gamma * E[sum_t d(y_t)]`` for a distance field ``d``, on the mean or on reparameterised samples.

    ``forward(tensordict [B], samples [S, B] or None)``: the mixture parameters and the fields are read from the
    per-actor tensordict; with ``on="reparam"`` the samples ``action [S, B, T, 2]`` from ``samples`` (the loop's
    draw, differentiable in the mixture's means and covariances: ``TrajectoryMixture.sample_from_noise``).
    Returns ``loss_relaxed``, its ``denominator_relaxed`` and the detached ``relaxed_distance``.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read by the loss; change them with ``set_keys(name=key)``."""

        logits: NestedKey = keys.LOGITS
        loc: NestedKey = keys.LOC
        scale_tril: NestedKey = keys.SCALE_TRIL
        action: NestedKey = keys.ACTION

    default_keys = _AcceptedKeys
    reads_mixture = True  # forward takes the step's TrajectoryMixture (rl_prior.objectives.combined)

    def __init__(
        self,
        field_loss: FieldLoss,
        *,
        on: str = "reparam",
        gamma: float = PAPER_GAMMA,
        reduction: Reduction = "mean",
    ) -> None:
        super().__init__()
        if on not in RELAXED_ON:
            raise ValueError(f"RelaxedPriorObjective: on must be one of {RELAXED_ON}, got {on!r}")
        self.field_loss, self.on, self.gamma = field_loss, on, float(gamma)
        self.reduction = reduction

    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        return [k.logits, k.loc, k.scale_tril] + ([k.action] if self.needs_samples else [])

    @property
    def out_keys(self) -> list[NestedKey]:
        return ["loss_relaxed", "denominator_relaxed", "relaxed_distance"]

    @property
    def needs_samples(self) -> bool:
        """True when ``forward`` reads the step's reparameterised samples (``on="reparam"``)."""
        return self.on == "reparam"

    def forward(
        self,
        tensordict: TensorDictBase,
        samples: TensorDictBase | None = None,
        *,
        dist: TrajectoryMixture | None = None,
    ) -> TensorDict:
        """The terms on ``tensordict [B]`` (and the loop's ``samples [S, B]``); ``dist``, optional: the mixture of
        the parameters in ``tensordict`` when the caller has built it (the training step's one mixture)."""
        k = self.tensor_keys
        if self.on == "mean":
            if dist is None:
                dist = TrajectoryMixture(tensordict.get(k.logits), tensordict.get(k.loc), tensordict.get(k.scale_tril))
            per_actor = self.field_loss(dist.mean, tensordict).sum(-1)
        else:
            if samples is None or samples.batch_dims != 2 or samples.batch_size[1:] != tensordict.batch_size:
                got = None if samples is None else list(samples.batch_size)
                raise ValueError(
                    f"RelaxedPriorObjective(on='reparam') reads the loop's samples: an [S, B] tensordict for the "
                    f"[B]={list(tensordict.batch_size)} actors, got {got}"
                )
            action = samples.get(k.action)
            if not action.requires_grad and tensordict.get(k.loc).requires_grad:
                raise ValueError(
                    "RelaxedPriorObjective(on='reparam') needs reparameterised samples (a gradient to the means and "
                    "covariances, e.g. TrajectoryMixture.sample_from_noise); these carry none"
                )
            per_actor = self.field_loss(action, tensordict).sum(-1).mean(0)
        loss = self.gamma * reduce_actors(per_actor, self.reduction)
        return TensorDict(
            {
                "loss_relaxed": loss,
                "denominator_relaxed": denominator(per_actor.numel(), self.reduction, loss),
                "relaxed_distance": per_actor.mean().detach(),
            },
            batch_size=[],
        )


class ReconstructionLoss(LossModule):
    """``weight * BCE(head logits, reachable mask max-pooled to the head's resolution)`` per pixel.

    Returns ``loss_reconstruction`` and its ``denominator_reconstruction``.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read by the loss; change them with ``set_keys(name=key)``."""

        logits: NestedKey = keys.RECONSTRUCTION_LOGITS
        reachable_mask: NestedKey = keys.REACHABLE_MASK

    default_keys = _AcceptedKeys

    def __init__(self, weight: float = 1.0, reduction: Reduction = "mean") -> None:
        super().__init__()
        self.weight = float(weight)
        self.reduction = reduction

    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        return [k.logits, k.reachable_mask]

    @property
    def out_keys(self) -> list[NestedKey]:
        return ["loss_reconstruction", "denominator_reconstruction"]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k = self.tensor_keys
        logits = tensordict.get(k.logits)  # [B, X', Y']
        mask = tensordict.get(k.reachable_mask).float()[:, None]
        target = F.adaptive_max_pool2d(mask, logits.shape[-2:])[:, 0]
        per_actor = F.binary_cross_entropy_with_logits(logits, target, reduction="none").mean((-2, -1))
        loss = self.weight * reduce_actors(per_actor, self.reduction)
        count = denominator(per_actor.numel(), self.reduction, loss)
        return TensorDict({"loss_reconstruction": loss, "denominator_reconstruction": count}, batch_size=[])
