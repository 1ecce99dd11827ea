"""The prior loss ``L_prior = E_{y ~ p(y|x)}[-r(y, x)]`` and its REINFORCE (score-function) estimators.

    grad L_prior  ~=  (1/S) sum_i -grad log p(y^i | x) r(y^i, x)                (paper section III)

``policy_gradient_surrogate`` is the pure function: a scalar whose ``.backward()`` is the estimate. The options
(all unbiased unless said otherwise; the unit tests check each against a closed-form gradient):

- ``estimator="trajectory"``: ``r(y) grad log p(y|x)`` with the mode-marginalised trajectory log-density.
- ``estimator="waypoint"``: ``sum_t r_t(y_t) grad log p_t(y_t|x)`` with the per-t marginal mixture density.
  Unbiased because each ``r_t`` depends on ``y_t`` only (true of Eqs. 1 and 2); lower variance, as each
  waypoint's reward is credited to its own waypoint only.
- ``baseline``: ``"none"``; ``"mean"`` (per-actor sample mean, including the sample itself: **biased**, it
  shrinks the gradient by exactly ``(S-1)/S``; kept because it is what people often write);
  ``"leave_one_out"`` (the mean of the other ``S-1`` samples; unbiased, Kool et al. 2019; it equals the
  ``"mean"`` estimate times ``S/(S-1)``); ``"critic"`` (a learned ``V(x)`` of the expected waypoint rewards,
  passed as ``baseline_value [..., T]``; unbiased because it does not depend on the samples).
- ``rao_blackwell_modes``: samples stratified over the K modes (``TrajectoryMixture.sample_stratified``) and the
  mode-weight gradient taken exactly, ``sum_k grad p(a^k|x) R_k`` with ``R_k`` the mode's sample mean return;
  only the Gaussian part is estimated by the score of the mode's own density, weighted by ``p(a^k|x)``.
  Baselines then act within each mode.
- ``normalize_advantage``: divides advantages by their per-actor standard deviation over the samples. A
  step-size heuristic: it changes each actor's gradient scale by a random factor, so it is **biased** (the
  direction per actor is kept); not used by default.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.envs import EnvBase
from torchrl.objectives import LossModule

from rl_prior import keys
from rl_prior.distributions import TrajectoryMixture, bivariate_normal_log_prob
from rl_prior.rewards import WaypointReward

Estimator = Literal["trajectory", "waypoint"]
Baseline = Literal["none", "mean", "leave_one_out", "critic"]
ESTIMATORS: tuple[str, ...] = ("trajectory", "waypoint")
BASELINES: tuple[str, ...] = ("none", "mean", "leave_one_out", "critic")


def sample_baseline(returns: Tensor, baseline: str, baseline_value: Tensor | None = None) -> Tensor:
    """The baseline subtracted from ``returns [S, ...]`` (sample dim first), broadcastable to it.

    ``"mean"`` includes the sample itself (biased by ``(S-1)/S``); ``"leave_one_out"`` is
    ``b_i = (sum_j R_j - R_i) / (S - 1)``; ``"critic"`` is ``baseline_value [...]`` (detached).
    """
    if baseline == "none":
        return torch.zeros((), dtype=returns.dtype, device=returns.device)
    s = returns.shape[0]
    if baseline in ("mean", "leave_one_out") and s < 2:
        raise ValueError(
            f"baseline={baseline!r} needs at least 2 samples per actor (per mode with Rao-Blackwell), got {s}"
        )
    if baseline == "mean":
        return returns.mean(0, keepdim=True)
    if baseline == "leave_one_out":
        return (returns.sum(0, keepdim=True) - returns) / (s - 1)
    if baseline == "critic":
        if baseline_value is None:
            raise ValueError("baseline='critic' needs baseline_value (the critic's V(x))")
        return baseline_value.detach().unsqueeze(0).expand_as(returns)
    raise ValueError(f"unknown baseline {baseline!r}; choose one of {BASELINES}")


def _normalize(adv: Tensor, eps: float = 1e-8) -> Tensor:
    return adv / (adv.std(0, keepdim=True) + eps)


def _check_inputs(dist: TrajectoryMixture, samples: Tensor, waypoint_rewards: Tensor, estimator: str) -> None:
    if estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; choose one of {ESTIMATORS}")
    batch, t = tuple(dist.batch_shape), dist.num_waypoints
    if samples.dim() != len(batch) + 3 or tuple(samples.shape[1:]) != (*batch, t, 2):
        raise ValueError(f"samples must be [S, {', '.join(map(str, batch))}, T={t}, 2], got {tuple(samples.shape)}")
    if tuple(waypoint_rewards.shape) != tuple(samples.shape[:-1]):
        raise ValueError(
            f"waypoint_rewards must be [S, ..., T] = {tuple(samples.shape[:-1])}, got {tuple(waypoint_rewards.shape)}"
        )
    if not torch.isfinite(waypoint_rewards).all():
        raise ValueError("waypoint_rewards has non-finite values (NaN or inf)")
    if not torch.isfinite(samples).all():
        raise ValueError("samples has non-finite values (NaN or inf)")


def policy_gradient_surrogate(
    dist: TrajectoryMixture,
    samples: Tensor,
    waypoint_rewards: Tensor,
    *,
    estimator: Estimator = "trajectory",
    baseline: Baseline = "none",
    rao_blackwell_modes: bool = False,
    normalize_advantage: bool = False,
    baseline_value: Tensor | None = None,
    reduction: str = "mean",
) -> Tensor:
    """A scalar whose gradient is the REINFORCE estimate of ``grad E_{y~p}[-r(y, x)]``, averaged over actors
    (``reduction="sum"``: summed, for callers that normalise over a global batch).

    Args:
        dist: the policy's ``TrajectoryMixture``, batch ``[...]`` (from one network forward).
        samples: ``[S, ..., T, 2]`` trajectories drawn from ``dist`` (``dist.sample``, or
            ``dist.sample_stratified`` when ``rao_blackwell_modes``); treated as constants.
        waypoint_rewards: ``[S, ..., T]`` the rewards ``r_t`` of each sample's waypoints; treated as constants.
        estimator, baseline, rao_blackwell_modes, normalize_advantage: see the module docstring.
        baseline_value: ``[..., T]`` the critic's expected waypoint rewards, for ``baseline="critic"``.

    The surrogate's value is not the loss (only its gradient is meaningful).
    """
    _check_inputs(dist, samples, waypoint_rewards, estimator)
    rewards = waypoint_rewards.detach()
    samples = samples.detach()
    if baseline == "critic" and baseline_value is not None:
        expected = (*dist.batch_shape, dist.num_waypoints)
        if tuple(baseline_value.shape) != expected:
            raise ValueError(f"baseline_value must be [..., T] = {expected}, got {tuple(baseline_value.shape)}")
    if rao_blackwell_modes:
        per_actor = _rao_blackwell_surrogate(
            dist, samples, rewards, estimator, baseline, normalize_advantage, baseline_value
        )
    elif estimator == "trajectory":
        returns = rewards.sum(-1)  # [S, ...]
        critic = None if baseline_value is None else baseline_value.sum(-1)
        adv = returns - sample_baseline(returns, baseline, critic)
        if normalize_advantage:
            adv = _normalize(adv)
        per_actor = -(adv * dist.log_prob(samples)).mean(0)
    else:
        adv = rewards - sample_baseline(rewards, baseline, baseline_value)  # [S, ..., T]
        if normalize_advantage:
            adv = _normalize(adv)
        per_actor = -(adv * dist.waypoint_log_prob(samples)).sum(-1).mean(0)
    if reduction == "mean":
        return per_actor.mean()
    if reduction == "sum":
        return per_actor.sum()
    raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")


def _rao_blackwell_surrogate(
    dist: TrajectoryMixture,
    samples: Tensor,
    rewards: Tensor,
    estimator: str,
    baseline: str,
    normalize_advantage: bool,
    baseline_value: Tensor | None,
) -> Tensor:
    """Per-actor surrogate of ``-[sum_k grad p(a^k|x) R_k + sum_k p(a^k|x) grad E_k[r]]``.

    ``R_k`` is the sample mean return of mode k, an unbiased estimate of ``E_k[r]`` independent of the logits,
    so the first term's gradient is unbiased; the second uses each mode's own Gaussian score.
    """
    k = dist.num_modes
    s = samples.shape[0]
    if s % k:
        raise ValueError(f"rao_blackwell_modes needs S to be a multiple of K={k} (stratified samples), got S={s}")
    n = s // k
    batch = tuple(dist.batch_shape)
    y = samples.view(n, k, *batch, dist.num_waypoints, 2)
    r = rewards.view(n, k, *batch, dist.num_waypoints)
    loc = dist.loc.expand(*batch, *dist.loc.shape[-3:]).movedim(-3, 0)  # [K, ..., T, 2]
    tril = dist.scale_tril.expand(*batch, *dist.scale_tril.shape[-4:]).movedim(-4, 0)
    log_n = bivariate_normal_log_prob(y, loc, tril)  # [n, K, ..., T]: each sample under its own mode
    critic = None if baseline_value is None else baseline_value.unsqueeze(0)  # same V(x) for every mode
    if estimator == "trajectory":
        returns = r.sum(-1)  # [n, K, ...]
        adv = returns - sample_baseline(returns, baseline, None if critic is None else critic.sum(-1))
        if normalize_advantage:
            adv = _normalize(adv)
        gaussian = (adv * log_n.sum(-1)).mean(0)  # [K, ...]
    else:
        adv = r - sample_baseline(r, baseline, critic)
        if normalize_advantage:
            adv = _normalize(adv)
        gaussian = (adv * log_n).sum(-1).mean(0)
    mode_return = r.sum(-1).mean(0)  # R_k, [K, ...]
    weights = dist.mode_probs.expand(*batch, k).movedim(-1, 0)  # [K, ...]
    return -((weights * mode_return).sum(0) + (weights.detach() * gaussian).sum(0))


def split_half_variance(dist: TrajectoryMixture, samples: Tensor, rewards: Tensor, options: dict) -> Tensor:
    """An estimate of the trace of the estimator's covariance, w.r.t. the mixture parameters, from its samples.

    The S samples are split into two halves (whole strata with Rao-Blackwell) giving two independent
    estimates ``g1, g2`` with S/2 samples each; ``E|g1 - g2|^2 = 2 tr Cov_{S/2} = 4 tr Cov_S``, so
    ``|g1 - g2|^2 / 4`` estimates ``tr Cov_S`` of the mean-reduced estimate. Gradients are taken w.r.t. the
    mixture parameters (the head's outputs), not the network weights: cheap, and comparable across models.
    """
    s = samples.shape[0]
    half = s // 2
    if options["rao_blackwell_modes"]:
        half = (s // dist.num_modes // 2) * dist.num_modes
    if half < (2 if options["baseline"] in ("mean", "leave_one_out") else 1):
        return torch.full((), float("nan"))
    params = [p for p in (dist.logits, dist.loc, dist.scale_tril) if p.requires_grad]
    if not params:
        return torch.full((), float("nan"))
    grads = []
    for part in (slice(0, half), slice(half, 2 * half)):
        g = torch.autograd.grad(
            policy_gradient_surrogate(dist, samples[part], rewards[part], **options), params, retain_graph=True
        )
        grads.append(torch.cat([x.reshape(-1) for x in g]))
    return ((grads[0] - grads[1]).square().sum() / 4).detach()


Sampler = Callable[[TrajectoryMixture, TensorDictBase, int, bool], Tensor]
"""``(dist, tensordict, num_samples, stratified) -> samples [S, B, T, 2]``: where a caller fixes the noise."""


@dataclass(frozen=True)
class EstimatorConfig:
    """How ``PriorPolicyGradientLoss`` estimates the gradient (see ``policy_gradient_surrogate``)."""

    num_samples: int = 48  # S per actor; a multiple of K = 16 so Rao-Blackwell stratification is exact
    estimator: Estimator = "waypoint"
    baseline: Baseline = "leave_one_out"
    rao_blackwell_modes: bool = False
    normalize_advantage: bool = False

    def __post_init__(self) -> None:
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"unknown estimator {self.estimator!r}; choose one of {ESTIMATORS}")
        if self.baseline not in BASELINES:
            raise ValueError(f"unknown baseline {self.baseline!r}; choose one of {BASELINES}")
        if self.num_samples < 1:
            raise ValueError(f"num_samples must be >= 1, got {self.num_samples}")


class PriorPolicyGradientLoss(LossModule):
    """``gamma * L_prior`` by REINFORCE, from the mixture parameters of one policy forward.

    Draws S samples per actor from the ``TrajectoryMixture`` the policy wrote into the tensordict, gets their
    waypoint rewards from ``reward`` (an ``EnvBase`` whose step returns ``waypoint_reward``, or a plain reward
    callable), and returns ``loss_prior`` (its gradient is the estimate). With ``baseline="critic"`` a TorchRL
    ``ValueOperator`` writing ``[B, T]`` expected waypoint rewards is fitted by ``loss_value`` (MSE to the mean
    sampled waypoint rewards) and used, detached, as the baseline.

    Diagnostics (detached): ``reward_mean`` (mean trajectory reward) and ``reward_std`` (its std over the
    samples, averaged over actors).
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read by the loss; change them with ``set_keys(name=key)``."""

        logits: NestedKey = keys.LOGITS
        loc: NestedKey = keys.LOC
        scale_tril: NestedKey = keys.SCALE_TRIL
        value: NestedKey = "state_value"

    default_keys = _AcceptedKeys

    def __init__(
        self,
        reward: EnvBase | WaypointReward,
        config: EstimatorConfig | None = None,
        *,
        gamma: float = 0.1,
        critic: torch.nn.Module | None = None,
        value_coef: float = 1.0,
        sampler: Sampler | None = None,
    ) -> None:
        super().__init__()
        self.config = config or EstimatorConfig()
        if self.config.baseline == "critic" and critic is None:
            raise ValueError("baseline='critic' needs a critic (a ValueOperator writing 'state_value' [B, T])")
        self.reward = reward
        self.critic = critic
        self.gamma = float(gamma)
        self.value_coef = float(value_coef)
        self.sampler = sampler
        self.log_variance = False  # set True to add ``estimator_variance`` (costs two extra surrogate grads)
        self.reduction = "mean"  # "sum": over actors, for callers that normalise over a global batch

    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        return [k.logits, k.loc, k.scale_tril]

    @property
    def out_keys(self) -> list[NestedKey]:
        out = ["loss_prior", "reward_mean", "reward_std"]
        return out + (["loss_value"] if self.critic is not None else [])

    def waypoint_rewards(self, tensordict: TensorDictBase, samples: Tensor) -> Tensor:
        """Rewards ``[S, B, T]`` of ``samples [S, B, T, 2]`` for the actors in ``tensordict [B]``."""
        if isinstance(self.reward, EnvBase):
            # stride-0 views of the per-actor sample: the env evaluates the reward once against [B]
            step_td = tensordict.expand(samples.shape[0], *tensordict.batch_size)
            step_td.set(keys.ACTION, samples)
            return self.reward.step(step_td).get(("next", keys.WAYPOINT_REWARD))
        return self.reward(samples, tensordict)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k, cfg = self.tensor_keys, self.config
        dist = TrajectoryMixture(tensordict.get(k.logits), tensordict.get(k.loc), tensordict.get(k.scale_tril))
        if cfg.rao_blackwell_modes and cfg.num_samples % dist.num_modes:
            raise ValueError(
                f"rao_blackwell_modes: num_samples={cfg.num_samples} must be a multiple of K={dist.num_modes}"
            )
        if self.sampler is not None:
            samples = self.sampler(dist, tensordict, cfg.num_samples, cfg.rao_blackwell_modes)
        elif cfg.rao_blackwell_modes:
            samples = dist.sample_stratified(cfg.num_samples // dist.num_modes)
        else:
            samples = dist.sample((cfg.num_samples,))
        rewards = self.waypoint_rewards(tensordict, samples).detach()
        out = {}
        baseline_value = None
        if self.critic is not None:
            value = self.critic(tensordict.copy()).get(k.value)  # a shallow copy: the input stays as it was
            target = rewards.mean(0)
            if value.shape != target.shape:
                raise ValueError(
                    f"critic must write {k.value} of shape [B, T]={tuple(target.shape)}, got {tuple(value.shape)}"
                )
            out["loss_value"] = self.value_coef * torch.nn.functional.mse_loss(value, target)
            baseline_value = value.detach()
        options = {
            "estimator": cfg.estimator,
            "baseline": cfg.baseline,
            "rao_blackwell_modes": cfg.rao_blackwell_modes,
            "normalize_advantage": cfg.normalize_advantage,
            "baseline_value": baseline_value if cfg.baseline == "critic" else None,
        }
        surrogate = policy_gradient_surrogate(dist, samples, rewards, reduction=self.reduction, **options)
        if self.log_variance:
            out["estimator_variance"] = split_half_variance(dist, samples, rewards, options)
        returns = rewards.sum(-1)
        out["loss_prior"] = self.gamma * surrogate
        out["reward_mean"] = returns.mean()
        out["reward_std"] = returns.std(0).mean() if returns.shape[0] > 1 else torch.zeros(())
        return TensorDict(out, batch_size=[])
