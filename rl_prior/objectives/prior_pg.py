"""The prior loss ``gamma * L_prior`` as a TorchRL ``LossModule`` over what one environment step produced.

It reads, as TorchRL's own losses do, only tensordict entries (``_AcceptedKeys``, renamed by ``set_keys``):
the ``S`` sampled trajectories ``action [S, B, T, 2]``, their rewards ``("next", "waypoint_reward")
[S, B, T]`` and the mixture parameters of the policy's one forward on ``[B]`` (broadcast over the samples,
as ``envs.broadcast_to_samples`` leaves them, or, cheaper, from the ``[B]`` tensordict they were broadcast
from: ``loss(stepped, per_actor)``, as the training loop calls it). It knows neither the environment nor how
the samples were drawn: the training loop (or a TorchRL collector) steps the environment. The estimator
maths is in ``rl_prior.objectives.estimators``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives import LossModule

from rl_prior import keys
from rl_prior.constants import PAPER_GAMMA
from rl_prior.distributions import TrajectoryMixture
from rl_prior.objectives.estimators import EstimatorConfig, policy_gradient_surrogate
from rl_prior.objectives.reduction import Reduction, denominator
from rl_prior.objectives.variance import split_half_variance


def shared_over_samples(value: Tensor, name: str) -> Tensor:
    """``value [S, B, ...]`` -> ``[B, ...]``: the per-actor entry every sample of an actor shares."""
    if value.shape[0] > 1 and value.stride(0) != 0 and not torch.equal(value[:1].expand_as(value), value):
        raise ValueError(
            f"{name}: the S samples of an actor must share one policy output (one forward on [B], broadcast "
            "over S); got different values along the sample dim"
        )
    return value[0]


def scale_gradient(x: Tensor, weight: float) -> Tensor:
    """``x`` in value; its gradient scaled by ``weight``: ``weight * x + (1 - weight) * stop_gradient(x)``."""
    return x if weight == 1.0 else weight * x + (1.0 - weight) * x.detach()


class PriorPolicyGradientLoss(LossModule):
    """``gamma * L_prior`` by REINFORCE on a stepped ``[S, B]`` tensordict (see the module docstring).

    Returns ``loss_prior`` (its gradient is the estimate) and the detached diagnostics ``reward_mean`` (mean
    trajectory reward) and ``reward_std`` (its std over the samples, averaged over actors); with
    ``diagnose=True`` also ``estimator_variance``, the split-half estimate of the estimator's variance on these
    samples (``split_half_variance``; two extra gradients, so only on logged steps). With a ``critic`` (a TorchRL
    ``ValueOperator`` writing ``[B, T]`` expected waypoint rewards) ``loss_value`` fits it (MSE to the mean
    sampled waypoint rewards) and it is used, detached, as the baseline of ``baseline="critic"``. Each term
    comes with its ``denominator_*`` (``rl_prior.objectives.reduction``): the actors with ``reduction="sum"``,
    1 for the critic's loss (a mean over this batch's actors). With
    ``rao_blackwell_modes`` the samples must be stratified, and ``sample_mode [S, B]`` says so.

    Examples:
        Two actors, S=4 samples each, rewards as the environment writes them:

        >>> from rl_prior.objectives.estimators import EstimatorConfig
        >>> params = {keys.LOGITS: torch.zeros(2, 3), keys.LOC: torch.zeros(2, 3, 5, 2),
        ...           keys.SCALE_TRIL: torch.eye(2).expand(2, 3, 5, 2, 2)}
        >>> td = TensorDict(params, batch_size=[2]).expand(4, 2)  # what broadcast_to_samples leaves
        >>> td = td.set(keys.ACTION, torch.randn(4, 2, 5, 2)).set(("next", keys.WAYPOINT_REWARD), torch.ones(4, 2, 5))
        >>> PriorPolicyGradientLoss(EstimatorConfig(num_samples=4))(td)["reward_mean"]
        tensor(5.)
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read by the loss; change them with ``set_keys(name=key)``."""

        action: NestedKey = keys.ACTION
        waypoint_reward: NestedKey = ("next", keys.WAYPOINT_REWARD)
        logits: NestedKey = keys.LOGITS
        loc: NestedKey = keys.LOC
        scale_tril: NestedKey = keys.SCALE_TRIL
        sample_mode: NestedKey = keys.SAMPLE_MODE
        value: NestedKey = "state_value"

    default_keys = _AcceptedKeys
    reads_mixture = True  # forward takes the step's TrajectoryMixture (rl_prior.objectives.combined)

    def __init__(
        self,
        config: EstimatorConfig | None = None,
        *,
        gamma: float = PAPER_GAMMA,
        critic: torch.nn.Module | None = None,
        value_coef: float = 1.0,
        logit_weight: float = 1.0,
        scale_tril_weight: float = 1.0,
        reduction: Reduction = "mean",
    ) -> None:
        super().__init__()
        for name, w in (("logit_weight", logit_weight), ("scale_tril_weight", scale_tril_weight)):
            if not 0.0 <= w <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {w}")
        self.logit_weight = float(logit_weight)
        self.scale_tril_weight = float(scale_tril_weight)
        self.config = config if config is not None else EstimatorConfig()
        if self.config.baseline == "critic" and critic is None:
            raise ValueError("baseline='critic' needs a critic (a ValueOperator writing 'state_value' [B, T])")
        if reduction not in ("mean", "sum"):
            raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")
        self.critic = critic
        self.gamma = float(gamma)
        self.value_coef = float(value_coef)
        self.reduction = reduction

    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        return [k.action, k.waypoint_reward, k.logits, k.loc, k.scale_tril]

    @property
    def out_keys(self) -> list[NestedKey]:
        out = ["loss_prior", "denominator_prior", "reward_mean", "reward_std", "estimator_variance"]
        return out + (["loss_value", "denominator_value"] if self.critic is not None else [])

    def distribution(self, tensordict: TensorDictBase, per_actor: TensorDictBase | None = None) -> TrajectoryMixture:
        """The policy's ``TrajectoryMixture`` ``[B]``: from ``per_actor [B]`` when given, else from the stepped
        ``[S, B]`` tensordict (whose S samples of an actor must share one policy output).

        ``per_actor`` is the tensordict the stepped one was broadcast from (``envs.broadcast_to_samples``), as
        the training loop passes it. Reading the ``[B]`` entries is the same mixture, and its gradient reaches
        the policy's output directly: through the ``[S, B]`` broadcast, autograd zero-fills an S-fold copy of
        every parameter's gradient and sums it back (most of a Rao-Blackwellised step's backward).
        """
        k = self.tensor_keys
        names = (k.logits, k.loc, k.scale_tril)
        if per_actor is not None:
            return TrajectoryMixture(*(per_actor.get(key) for key in names))
        return TrajectoryMixture(*(shared_over_samples(tensordict.get(key), str(key)) for key in names))

    def forward(
        self,
        tensordict: TensorDictBase,
        per_actor: TensorDictBase | None = None,
        *,
        dist: TrajectoryMixture | None = None,
        diagnose: bool = False,
    ) -> TensorDict:
        """The loss terms of a stepped ``[S, B]`` tensordict; ``per_actor [B]``, optional, is the tensordict it
        was broadcast from: the mixture parameters are then read there (see ``distribution``); ``dist``, optional,
        is their mixture ``[B]`` when the caller has built it (the training step's one mixture). ``diagnose``
        adds ``estimator_variance``."""
        k, cfg = self.tensor_keys, self.config
        if tensordict.batch_dims != 2:
            raise ValueError(
                f"PriorPolicyGradientLoss reads a stepped [S, B] tensordict (S samples of B actors), got batch "
                f"{list(tensordict.batch_size)}; a collector's [B] batch is one sample per actor: unsqueeze(0)"
            )
        if per_actor is not None and per_actor.batch_size != tensordict.batch_size[1:]:
            raise ValueError(
                f"per_actor must be the [B] tensordict the stepped one was broadcast from: batch "
                f"{list(tensordict.batch_size[1:])}, got {list(per_actor.batch_size)}"
            )
        if dist is not None and tuple(dist.batch_shape) != tuple(tensordict.batch_size[1:]):
            raise ValueError(
                f"dist must be the mixture of the [B]={list(tensordict.batch_size[1:])} actors, got batch "
                f"{list(dist.batch_shape)}"
            )
        dist = raw = dist if dist is not None else self.distribution(tensordict, per_actor)
        if self.logit_weight != 1.0 or self.scale_tril_weight != 1.0:
            # less through the logits: the prior shapes the modes more than it re-weights them; less through the
            # covariances: it moves the modes more than it narrows them (issue 11: the trade-offs with minADE)
            logits = scale_gradient(dist.logits, self.logit_weight)
            tril = scale_gradient(dist.scale_tril, self.scale_tril_weight)
            dist = TrajectoryMixture(logits, dist.loc, tril, validate_args=False)
        samples = tensordict.get(k.action)
        rewards = tensordict.get(k.waypoint_reward).detach()
        modes = tensordict.get(k.sample_mode, None) if cfg.rao_blackwell_modes else None
        out = {}
        baseline_value = None
        if self.critic is not None:
            observed = (tensordict[0] if per_actor is None else per_actor).copy()  # the critic writes into the copy
            value = self.critic(observed).get(k.value)
            target = rewards.mean(0)
            if value.shape != target.shape:
                raise ValueError(
                    f"critic must write {k.value} of shape [B, T]={tuple(target.shape)}, got {tuple(value.shape)}"
                )
            out["loss_value"] = self.value_coef * torch.nn.functional.mse_loss(value, target)
            out["denominator_value"] = denominator(target.shape[0], "mean", value)  # mse_loss: already a mean
            baseline_value = value.detach()
        surrogate = policy_gradient_surrogate(
            dist, samples, rewards, cfg, baseline_value=baseline_value, sample_modes=modes, reduction=self.reduction
        )
        returns = rewards.sum(-1)
        out["loss_prior"] = self.gamma * surrogate
        out["denominator_prior"] = denominator(dist.batch_shape.numel(), self.reduction, rewards)
        out["reward_mean"] = returns.mean()
        out["reward_std"] = returns.std(0).mean() if returns.shape[0] > 1 else torch.zeros((), device=returns.device)
        if diagnose:  # the unweighted estimator's variance w.r.t. the mixture parameters (raw: before scaling)
            all_modes = tensordict.get(k.sample_mode, None)
            out["estimator_variance"] = split_half_variance(
                raw, samples, rewards, cfg, baseline_value=baseline_value, sample_modes=all_modes
            )
        return TensorDict(out, batch_size=[])
