"""The combined objective ``L = beta * L_symmetric + gamma * L_prior`` (paper section IV; no detection term
``alpha * L_det`` here: the predictor consumes tracked states), plus the ablations' terms."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.objectives import LossModule

from rl_prior.distributions import TrajectoryMixture
from rl_prior.objectives.mtp import MTPLoss
from rl_prior.objectives.prior_pg import PriorPolicyGradientLoss


def total_loss(losses: TensorDictBase) -> Tensor:
    """Sum of the ``loss_*`` terms (each already carries its weight)."""
    terms = [v for k, v in losses.items() if isinstance(k, str) and k.startswith("loss_")]
    if not terms:
        raise ValueError("total_loss: no loss_* terms in the tensordict")
    return torch.stack(terms).sum()


def _reads_samples(loss: torch.nn.Module) -> bool:
    """Whether a per-actor loss also reads the step's samples (``loss.needs_samples``, e.g. the relaxation)."""
    return bool(getattr(loss, "needs_samples", False))


def _mixture_kwargs(loss: torch.nn.Module, dist: TrajectoryMixture | None) -> dict:
    """``{"dist": dist}`` for a loss that takes the step's mixture (``loss.reads_mixture``), else nothing."""
    return {"dist": dist} if dist is not None and getattr(loss, "reads_mixture", False) else {}


class PriorForecastObjective(torch.nn.Module):
    """Every loss of one training step, on what the policy and the environment wrote.

    ``forward(actors, stepped)``: ``actors [B]`` is the reset tensordict after the policy's one forward (the
    mixture parameters, the ground truth, the prior masks); ``stepped [S, B]`` holds the loop's ``S`` samples
    (``action``), stepped in the environment (``("next", "waypoint_reward")``) when there is a ``prior`` loss
    (which reads the mixture parameters from ``actors``: see ``PriorPolicyGradientLoss.distribution``).
    ``mtp`` and ``prior`` may each be None (the MTP-only baseline, or a prior-only study); ``extra`` holds
    further per-actor losses (relaxed priors, reconstruction); one whose ``needs_samples`` is true reads the
    step's reparameterised samples too, ``loss(actors, stepped)`` (the relaxation on samples). ``dist``, optional:
    the step's one ``TrajectoryMixture`` of the parameters in ``actors`` (the training loop's, which it sampled
    from), handed to every loss that reads the mixture (``reads_mixture``) instead of each building its own.
    Returns the union of their terms and their ``denominator_*``; ``total_loss`` sums the ``loss_*`` ones.
    ``diagnose`` asks the prior loss for its costlier diagnostics (``estimator_variance``).
    """

    def __init__(
        self,
        mtp: MTPLoss | None = None,
        prior: PriorPolicyGradientLoss | None = None,
        extra: Sequence[LossModule] = (),
    ) -> None:
        super().__init__()
        self.per_actor = torch.nn.ModuleList([m for m in (mtp, *extra) if m is not None])
        if prior is None and not len(self.per_actor):
            raise ValueError("PriorForecastObjective needs at least one loss")
        self.mtp, self.prior = mtp, prior

    @property
    def needs_samples(self) -> bool:
        """True when ``forward`` reads the step's samples: a REINFORCE prior term, or a loss on samples."""
        return self.needs_rewards or self.reparameterised

    @property
    def needs_rewards(self) -> bool:
        """True when the samples must be stepped in the environment (REINFORCE reads their rewards)."""
        return self.prior is not None

    @property
    def reparameterised(self) -> bool:
        """True when a loss takes gradients through the samples (drawn with autograd on, not as constants)."""
        return any(_reads_samples(loss) for loss in self.per_actor)

    def forward(
        self,
        actors: TensorDictBase,
        stepped: TensorDictBase | None = None,
        *,
        dist: TrajectoryMixture | None = None,
        diagnose: bool = False,
    ) -> TensorDict:
        out = TensorDict({}, batch_size=[])
        if stepped is None and self.needs_samples:
            raise ValueError(
                "this objective needs the stepped [S, B] samples (a loss reads them): forward(actors, stepped)"
            )
        for loss in self.per_actor:
            kw = _mixture_kwargs(loss, dist)
            out.update(loss(actors, stepped, **kw) if _reads_samples(loss) else loss(actors, **kw))
        if self.prior is not None:  # the mixture parameters read per actor, [B]
            out.update(self.prior(stepped, actors, diagnose=diagnose, **_mixture_kwargs(self.prior, dist)))
        return out
