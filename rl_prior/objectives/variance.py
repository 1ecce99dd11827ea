"""The training diagnostic of the prior estimator: its variance from one step's own samples
(``split_half_variance``, logged in training). The offline study of every option's variance, bias and cost
against S is ``rl_prior.studies.gradient``."""

from __future__ import annotations

import torch
from torch import Tensor

from rl_prior.distributions import TrajectoryMixture
from rl_prior.objectives.estimators import EstimatorConfig, policy_gradient_surrogate


def split_half_variance(
    dist: TrajectoryMixture,
    samples: Tensor,
    rewards: Tensor,
    config: EstimatorConfig,
    *,
    baseline_value: Tensor | None = None,
    sample_modes: Tensor | None = None,
) -> Tensor:
    """An estimate of the trace of the estimator's covariance, w.r.t. the mixture parameters, from its samples.

    The S samples are split into two halves (whole strata with Rao-Blackwell) giving two independent
    estimates ``g1, g2`` with S/2 samples each; ``E|g1 - g2|^2 = 2 tr Cov_{S/2} = 4 tr Cov_S``, so
    ``|g1 - g2|^2 / 4`` estimates ``tr Cov_S`` of the mean-reduced estimate. Gradients are taken w.r.t. the
    mixture parameters (the head's outputs), not the network weights: cheap, and comparable across models.
    NaN when the halves are too small for the baseline, or the parameters need no gradient.
    """
    s = samples.shape[0]
    per_stratum = s // dist.num_modes // 2 if config.rao_blackwell_modes else s // 2  # samples per half (per mode)
    half = per_stratum * dist.num_modes if config.rao_blackwell_modes else per_stratum
    needs_two = config.baseline in ("mean", "leave_one_out") or config.normalize_advantage
    if per_stratum < (2 if needs_two else 1):
        return torch.full((), float("nan"))
    params = [p for p in (dist.logits, dist.loc, dist.scale_tril) if p.requires_grad]
    if not params:
        return torch.full((), float("nan"))
    grads = []
    for part in (slice(0, half), slice(half, 2 * half)):
        modes = None if sample_modes is None else sample_modes[part]
        surrogate = policy_gradient_surrogate(
            dist, samples[part], rewards[part], config, baseline_value=baseline_value, sample_modes=modes
        )
        g = torch.autograd.grad(surrogate, params, retain_graph=True)
        grads.append(torch.cat([x.reshape(-1) for x in g]))
    return ((grads[0] - grads[1]).square().sum() / 4).detach()
