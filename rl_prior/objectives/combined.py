"""The combined objective ``L = beta * L_symmetric + gamma * L_prior`` (paper section IV; no detection term
``alpha * L_det`` here: the predictor consumes tracked states)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.objectives import LossModule

from rl_prior.objectives.mtp import MTPLoss
from rl_prior.objectives.prior_pg import PriorPolicyGradientLoss


def total_loss(losses: TensorDictBase) -> Tensor:
    """Sum of the ``loss_*`` terms (each already carries its weight)."""
    terms = [v for k, v in losses.items() if isinstance(k, str) and k.startswith("loss_")]
    if not terms:
        raise ValueError("total_loss: no loss_* terms in the tensordict")
    return torch.stack(terms).sum()


class PriorForecastObjective(torch.nn.Module):
    """Runs the policy once on the actor batch, then every loss on its output.

    ``policy`` writes the mixture parameters; ``mtp`` and ``prior`` may each be None (the MTP-only baseline,
    or a prior-only study); ``extra`` holds further loss modules (relaxed priors, reconstruction). Returns the
    union of their terms; ``total_loss`` sums the ``loss_*`` ones.
    """

    def __init__(
        self,
        policy: TensorDictModuleBase,
        mtp: MTPLoss | None = None,
        prior: PriorPolicyGradientLoss | None = None,
        extra: Sequence[LossModule] = (),
    ) -> None:
        super().__init__()
        self.losses = torch.nn.ModuleList([m for m in (mtp, prior, *extra) if m is not None])
        if not len(self.losses):
            raise ValueError("PriorForecastObjective needs at least one loss")
        self.policy, self.mtp, self.prior = policy, mtp, prior

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        tensordict = self.policy(tensordict)
        out = TensorDict({}, batch_size=[])
        for loss in self.losses:
            out.update(loss(tensordict))
        return out
