"""The REINFORCE (score-function) estimators of the prior loss ``L_prior = E_{y ~ p(y|x)}[-r(y, x)]``.

    grad L_prior  ~=  (1/S) sum_i -grad log p(y^i | x) r(y^i, x)                (paper section III)

``policy_gradient_surrogate`` is the pure function: a scalar whose ``.backward()`` is the estimate. Its options
are one ``EstimatorConfig`` (also the training config's ``objective.estimator`` section); all are unbiased
unless said otherwise, and the unit tests check each against a closed-form gradient:

- ``kind="trajectory"``: ``r(y) grad log p(y|x)`` with the mode-marginalised trajectory log-density.
- ``kind="waypoint"``: ``sum_t r_t(y_t) grad log p_t(y_t|x)`` with the per-t marginal mixture density.
  Unbiased because each ``r_t`` depends on ``y_t`` only (true of Eqs. 1 and 2); lower variance, as each
  waypoint's reward is credited to its own waypoint only.
- ``baseline``: ``"none"``; ``"mean"`` (per-actor sample mean, including the sample itself: **biased**, it
  shrinks the gradient by exactly ``(S-1)/S``; kept because it is what people often write);
  ``"leave_one_out"`` (the mean of the other ``S-1`` samples; unbiased, Kool et al. 2019; it equals the
  ``"mean"`` estimate times ``S/(S-1)``); ``"critic"`` (a learned ``V(x)`` of the expected waypoint rewards,
  passed as ``baseline_value [..., T]``; unbiased because it does not depend on the samples).
- ``rao_blackwell_modes``: samples stratified over the K modes (``TrajectoryMixture.sample_stratified``: sample ``s``
  from mode ``s % K``, checked on the modes the samples were drawn from) and the mode-weight gradient taken
  exactly, ``sum_k grad p(a^k|x) R_k`` with ``R_k`` the mode's sample mean return;
  only the Gaussian part is estimated by the score of the mode's own density, weighted by ``p(a^k|x)``.
  Baselines then act within each mode.
- ``normalize_advantage``: divides advantages by their per-actor standard deviation over the samples. A
  step-size heuristic: it changes each actor's gradient scale by a random factor, so it is **biased** (the
  direction per actor is kept); not used by default. It needs 2 or more samples per actor (per mode with
  Rao-Blackwell): the spread of one sample is undefined.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from rl_prior.distributions import TrajectoryMixture, bivariate_normal_log_prob
from rl_prior.finite import all_finite, inner_checks
from rl_prior.objectives.reduction import Reduction, reduce_actors

Estimator = Literal["trajectory", "waypoint"]
Baseline = Literal["none", "mean", "leave_one_out", "critic"]
ESTIMATORS: tuple[str, ...] = ("trajectory", "waypoint")
"""The score's level, ``EstimatorConfig.kind``."""
ESTIMATOR_BASELINES: tuple[str, ...] = ("none", "mean", "leave_one_out", "critic")
"""``EstimatorConfig.baseline`` (not the forecasting baselines, ``rl_prior.baselines.BASELINES``)."""


@dataclass(frozen=True)
class EstimatorConfig:
    """How the prior's gradient is estimated (see the module docstring); validated on construction."""

    num_samples: int = 48  # S per actor; a multiple of K = 16 so Rao-Blackwell stratification is exact
    kind: str = "waypoint"  # the score's level: trajectory | waypoint (an ``Estimator``)
    baseline: str = "leave_one_out"  # none | mean (biased) | leave_one_out | critic (a ``Baseline``)
    rao_blackwell_modes: bool = False  # stratify the samples over the modes, exact mode-weight gradient
    normalize_advantage: bool = False  # biased step-size heuristic; needs 2+ samples per actor (per mode)

    def __post_init__(self) -> None:
        if self.kind not in ESTIMATORS:
            raise ValueError(f"unknown estimator kind {self.kind!r}; choose one of {ESTIMATORS}")
        if self.baseline not in ESTIMATOR_BASELINES:
            raise ValueError(f"unknown baseline {self.baseline!r}; choose one of {ESTIMATOR_BASELINES}")
        if self.num_samples < 1:
            raise ValueError(f"num_samples must be >= 1, got {self.num_samples}")
        if self.baseline in ("leave_one_out", "mean") and self.num_samples < 2:
            raise ValueError(f"baseline={self.baseline} needs num_samples >= 2, got {self.num_samples}")
        if self.normalize_advantage and self.num_samples < 2:
            raise ValueError(
                "normalize_advantage divides by the advantages' std over the samples: it needs num_samples >= 2, "
                f"got {self.num_samples}"
            )

    @property
    def name(self) -> str:
        """``kind/baseline[/rao_blackwell][/normalized]``, for tables."""
        parts = [self.kind, self.baseline]
        if self.rao_blackwell_modes:
            parts.append("rao_blackwell")
        if self.normalize_advantage:
            parts.append("normalized")
        return "/".join(parts)

    @property
    def unbiased(self) -> bool:
        """False for the options documented as biased (plain mean baseline, advantage normalisation)."""
        return self.baseline != "mean" and not self.normalize_advantage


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
    raise ValueError(f"unknown baseline {baseline!r}; choose one of {ESTIMATOR_BASELINES}")


def stratified_modes(num_samples: int, num_modes: int) -> Tensor:
    """The mode of each of ``num_samples`` stratified samples (``TrajectoryMixture.sample_stratified``):
    sample ``s`` comes from mode ``s % K``. ``[S]`` int64."""
    return torch.arange(num_samples) % num_modes


def _normalize(adv: Tensor, eps: float = 1e-5) -> Tensor:
    """``adv / std`` over the S samples; an actor whose advantages spread less than ``eps`` gets zeros.

    The floor is far above float32 rounding of O(1) rewards: equal rewards leave ~1e-7 noise in their
    leave-one-out advantages, which a tiny epsilon would blow up to O(1) values.
    """
    if adv.shape[0] < 2:
        raise ValueError(
            "normalize_advantage needs at least 2 samples per actor (per mode with Rao-Blackwell): the std of "
            f"{adv.shape[0]} sample is undefined"
        )
    std = adv.std(0, keepdim=True)
    return torch.where(std > eps, adv / std.clamp_min(eps), torch.zeros_like(adv))


def _check_inputs(dist: TrajectoryMixture, samples: Tensor, waypoint_rewards: Tensor) -> None:
    batch, t = tuple(dist.batch_shape), dist.num_waypoints
    if samples.dim() != len(batch) + 3 or tuple(samples.shape[1:]) != (*batch, t, 2):
        raise ValueError(f"samples must be [S, {', '.join(map(str, batch))}, T={t}, 2], got {tuple(samples.shape)}")
    if tuple(waypoint_rewards.shape) != tuple(samples.shape[:-1]):
        raise ValueError(
            f"waypoint_rewards must be [S, ..., T] = {tuple(samples.shape[:-1])}, got {tuple(waypoint_rewards.shape)}"
        )
    if not inner_checks():  # in a training step: the env checked the rewards' inputs, the loop checks the loss
        return
    if not all_finite(waypoint_rewards):
        raise ValueError("waypoint_rewards has non-finite values (NaN or inf)")
    if not all_finite(samples):
        raise ValueError("samples has non-finite values (NaN or inf)")


def _check_stratified(sample_modes: Tensor | None, num_samples: int, num_modes: int) -> None:
    if num_samples % num_modes:
        raise ValueError(
            f"rao_blackwell_modes needs S to be a multiple of K={num_modes} (stratified samples), got S={num_samples}"
        )
    if sample_modes is None:
        raise ValueError(
            "rao_blackwell_modes needs sample_modes, the modes the samples were drawn from, to check that they "
            "are stratified (TrajectoryMixture.sample_stratified draws from stratified_modes(S, K))"
        )
    if sample_modes.shape[0] == num_samples and not inner_checks():  # the loop draws them stratified
        return
    expected = stratified_modes(num_samples, num_modes).to(sample_modes.device)
    expected = expected.view(-1, *([1] * (sample_modes.dim() - 1)))
    if sample_modes.shape[0] != num_samples or not bool((sample_modes == expected).all()):
        raise ValueError(
            "rao_blackwell_modes needs stratified samples (sample s drawn from mode s % K, as "
            "TrajectoryMixture.sample_stratified draws them); these come from other modes (e.g. dist.sample)"
        )


def policy_gradient_surrogate(
    dist: TrajectoryMixture,
    samples: Tensor,
    waypoint_rewards: Tensor,
    config: EstimatorConfig | None = None,
    *,
    baseline_value: Tensor | None = None,
    sample_modes: Tensor | None = None,
    reduction: Reduction = "mean",
) -> Tensor:
    """A scalar whose gradient is the REINFORCE estimate of ``grad E_{y~p}[-r(y, x)]``, averaged over actors
    (``reduction="sum"``: summed, for callers that normalise over a global batch).

    Args:
        dist: the policy's ``TrajectoryMixture``, batch ``[...]`` (from one network forward).
        samples: ``[S, ..., T, 2]`` trajectories drawn from ``dist`` (``dist.sample``, or
            ``dist.sample_stratified`` when ``rao_blackwell_modes``); treated as constants.
        waypoint_rewards: ``[S, ..., T]`` the rewards ``r_t`` of each sample's waypoints; treated as constants.
        config: the options (default ``EstimatorConfig()``; its ``num_samples`` is not read here).
        baseline_value: ``[..., T]`` the critic's expected waypoint rewards, for ``baseline="critic"``.
        sample_modes: ``[S, ...]`` or ``[S]``, the mode each sample was drawn from; required with
            ``rao_blackwell_modes``, which rejects samples that are not stratified.

    The surrogate's value is not the loss (only its gradient is meaningful).

    Examples:
        >>> dist = TrajectoryMixture(torch.zeros(3, 2), torch.zeros(3, 2, 4, 2), torch.eye(2).expand(3, 2, 4, 2, 2))
        >>> y = torch.randn(8, 3, 4, 2)  # 8 draws from dist: every mode is N(0, I); losses never sample (the loop does)
        >>> policy_gradient_surrogate(dist, y, (y[..., 1] > 0).float(), EstimatorConfig()).shape
        torch.Size([])
    """
    cfg = config if config is not None else EstimatorConfig()
    _check_inputs(dist, samples, waypoint_rewards)
    rewards = waypoint_rewards.detach()
    samples = samples.detach()
    if cfg.baseline == "critic" and baseline_value is not None:
        expected = (*dist.batch_shape, dist.num_waypoints)
        if tuple(baseline_value.shape) != expected:
            raise ValueError(f"baseline_value must be [..., T] = {expected}, got {tuple(baseline_value.shape)}")
    critic = baseline_value if cfg.baseline == "critic" else None
    if cfg.rao_blackwell_modes:
        _check_stratified(sample_modes, samples.shape[0], dist.num_modes)
        per_actor = _rao_blackwell_surrogate(dist, samples, rewards, cfg, critic)
    elif cfg.kind == "trajectory":
        returns = rewards.sum(-1)  # [S, ...]
        adv = returns - sample_baseline(returns, cfg.baseline, None if critic is None else critic.sum(-1))
        if cfg.normalize_advantage:
            adv = _normalize(adv)
        per_actor = -(adv * dist.log_prob(samples)).mean(0)
    else:
        adv = rewards - sample_baseline(rewards, cfg.baseline, critic)  # [S, ..., T]
        if cfg.normalize_advantage:
            adv = _normalize(adv)
        per_actor = -(adv * dist.waypoint_log_prob(samples)).sum(-1).mean(0)
    return reduce_actors(per_actor, reduction)


def _rao_blackwell_surrogate(
    dist: TrajectoryMixture, samples: Tensor, rewards: Tensor, cfg: EstimatorConfig, baseline_value: Tensor | None
) -> Tensor:
    """Per-actor surrogate of ``-[sum_k grad p(a^k|x) R_k + sum_k p(a^k|x) grad E_k[r]]``.

    ``R_k`` is the sample mean return of mode k, an unbiased estimate of ``E_k[r]`` independent of the logits,
    so the first term's gradient is unbiased; the second uses each mode's own Gaussian score.
    """
    k = dist.num_modes
    n = samples.shape[0] // k
    batch = tuple(dist.batch_shape)
    y = samples.view(n, k, *batch, dist.num_waypoints, 2)
    r = rewards.view(n, k, *batch, dist.num_waypoints)
    loc = dist.loc.expand(*batch, *dist.loc.shape[-3:]).movedim(-3, 0)  # [K, ..., T, 2]
    tril = dist.scale_tril.expand(*batch, *dist.scale_tril.shape[-4:]).movedim(-4, 0)
    log_n = bivariate_normal_log_prob(y, loc, tril)  # [n, K, ..., T]: each sample under its own mode
    critic = None if baseline_value is None else baseline_value.unsqueeze(0)  # same V(x) for every mode
    if cfg.kind == "trajectory":
        returns = r.sum(-1)  # [n, K, ...]
        adv = returns - sample_baseline(returns, cfg.baseline, None if critic is None else critic.sum(-1))
        if cfg.normalize_advantage:
            adv = _normalize(adv)
        gaussian = (adv * log_n.sum(-1)).mean(0)  # [K, ...]
    else:
        adv = r - sample_baseline(r, cfg.baseline, critic)
        if cfg.normalize_advantage:
            adv = _normalize(adv)
        gaussian = (adv * log_n).sum(-1).mean(0)
    mode_return = r.sum(-1).mean(0)  # R_k, [K, ...]
    weights = dist.mode_probs.expand(*batch, k).movedim(-1, 0)  # [K, ...]
    return -((weights * mode_return).sum(0) + (weights.detach() * gaussian).sum(0))
