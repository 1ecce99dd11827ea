"""The supervised, map- and SDV-agnostic MTP loss (paper section IV, after Cui et al. 2019)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives import LossModule

from rl_prior import keys
from rl_prior.constants import PAPER_BETA
from rl_prior.distributions import TrajectoryMixture
from rl_prior.finite import inner_checks
from rl_prior.objectives.reduction import denominator


def closest_mode(loc: Tensor, future: Tensor, future_valid: Tensor) -> Tensor:
    """``k_hat = argmin_k dist(mu^k, y^gt)``: the mode whose mean trajectory is closest to the ground truth, by mean
    euclidean distance over the valid waypoints. ``loc [..., K, T, 2]``, ``future [..., T, 2]``,
    ``future_valid [..., T]`` -> ``[...]`` int64."""
    valid = future_valid.to(loc.dtype)
    gt = torch.where(future_valid[..., None], future, torch.zeros_like(future))
    dist = torch.linalg.vector_norm(loc - gt.unsqueeze(-3), dim=-1)  # [..., K, T]
    mean_dist = (dist * valid.unsqueeze(-2)).sum(-1) / valid.sum(-1, keepdim=True).clamp_min(1.0)
    return mean_dist.argmin(-1)


def symmetric_loss(dist: TrajectoryMixture, future: Tensor, future_valid: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``L_symmetric = -sum_k 1(k = k_hat) [log p(a^k | x) + sum_t log N(y_t^gt | mu_t^k, Sigma_t^k)]`` per actor.

    Only valid ground-truth waypoints enter the sum. Returns ``(loss, nll, mode_ce)``, each ``[...]``; ``loss =
    mode_ce + nll``.
    """
    gt = torch.where(future_valid[..., None], future, torch.zeros_like(future))
    k_hat = closest_mode(dist.loc, gt, future_valid)
    log_n = dist.waypoint_component_log_prob(gt)  # [..., K, T]
    log_n_hat = log_n.gather(-2, k_hat[..., None, None].expand(*k_hat.shape, 1, log_n.shape[-1])).squeeze(-2)
    nll = -(log_n_hat * future_valid.to(log_n.dtype)).sum(-1)
    mode_ce = -dist.mode_log_probs.gather(-1, k_hat[..., None]).squeeze(-1)
    return mode_ce + nll, nll, mode_ce


class MTPLoss(LossModule):
    """``beta * L_symmetric``, averaged over the actors that have at least one valid ground-truth waypoint.

    Reads the mixture parameters the policy wrote (``keys.LOGITS``, ``keys.LOC``, ``keys.SCALE_TRIL``), or the
    step's mixture of them when given (``forward(td, dist=...)``, as the training loop hands it), and the
    ground truth; the policy is not re-run. Returns ``loss_symmetric`` (weighted, the term to optimise), its
    ``denominator_symmetric`` (the supervised actors with ``reduction="sum"``) and the unweighted, detached
    diagnostics ``symmetric_nll``, ``symmetric_mode_ce`` and ``num_supervised``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from rl_prior import keys
        >>> td = TensorDict({keys.LOGITS: torch.zeros(4, 16), keys.LOC: torch.zeros(4, 16, 11, 2),
        ...     keys.SCALE_TRIL: torch.eye(2).expand(4, 16, 11, 2, 2), keys.FUTURE: torch.zeros(4, 11, 2),
        ...     keys.FUTURE_VALID: torch.ones(4, 11, dtype=torch.bool)}, [4])
        >>> sorted(k for k in MTPLoss(beta=0.1)(td).keys() if k.startswith("loss_"))
        ['loss_symmetric']
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read by the loss; change them with ``set_keys(name=key)``."""

        logits: NestedKey = keys.LOGITS
        loc: NestedKey = keys.LOC
        scale_tril: NestedKey = keys.SCALE_TRIL
        future: NestedKey = keys.FUTURE
        future_valid: NestedKey = keys.FUTURE_VALID

    default_keys = _AcceptedKeys
    reads_mixture = True  # forward takes the step's TrajectoryMixture (rl_prior.objectives.combined)

    def __init__(self, beta: float = PAPER_BETA, reduction: str = "mean") -> None:
        super().__init__()
        if reduction not in ("mean", "sum"):
            raise ValueError(f"MTPLoss: reduction must be 'mean' or 'sum', got {reduction!r}")
        self.beta = float(beta)
        self.reduction = reduction  # "sum": over supervised actors, for callers that normalise globally

    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        return [k.logits, k.loc, k.scale_tril, k.future, k.future_valid]

    @property
    def out_keys(self) -> list[NestedKey]:
        return ["loss_symmetric", "denominator_symmetric", "symmetric_nll", "symmetric_mode_ce", "num_supervised"]

    def forward(self, tensordict: TensorDictBase, dist: TrajectoryMixture | None = None) -> TensorDict:
        """The terms on ``tensordict [B]``; ``dist``: the mixture of its parameters, when the caller has built it
        (the training step's one mixture), else built here from ``tensordict``."""
        k = self.tensor_keys
        if dist is None:
            dist = TrajectoryMixture(tensordict.get(k.logits), tensordict.get(k.loc), tensordict.get(k.scale_tril))
        future, valid = tensordict.get(k.future), tensordict.get(k.future_valid)
        if future.shape[:-2] != dist.batch_shape or future.shape[-2] != dist.num_waypoints:
            raise ValueError(
                f"MTPLoss: ground truth {tuple(future.shape)} does not match the mixture's batch "
                f"{tuple(dist.batch_shape)} and T={dist.num_waypoints}"
            )
        if inner_checks() and not torch.isfinite(future[valid]).all():  # in a step: checked at reset
            raise ValueError("MTPLoss: the ground truth has non-finite values at waypoints marked valid")
        loss, nll, ce = symmetric_loss(dist, future, valid)
        supervised = valid.any(-1).to(loss.dtype)
        n = supervised.sum()
        denom = n.clamp_min(1.0)
        total = (loss * supervised).sum()
        return TensorDict(
            {
                "loss_symmetric": self.beta * (total / denom if self.reduction == "mean" else total),
                "denominator_symmetric": denominator(n, self.reduction, loss),
                "symmetric_nll": ((nll * supervised).sum() / denom).detach(),
                "symmetric_mode_ce": ((ce * supervised).sum() / denom).detach(),
                "num_supervised": n.detach(),
            },
            batch_size=[],
        )
