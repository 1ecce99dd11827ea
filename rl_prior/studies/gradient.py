"""A study of every prior-estimator option's variance, bias and cost against S on a policy's real batches
(``gradient_study``, notebooks/estimator_variance_trained.ipynb), against a reference gradient w.r.t. the
mixture parameters (``reference_gradient``); offline, never run by training (whose own diagnostic is
``rl_prior.objectives.variance.split_half_variance``)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, fields

import torch
from torch import Tensor

from rl_prior.distributions import TrajectoryMixture
from rl_prior.objectives.estimators import EstimatorConfig, policy_gradient_surrogate, stratified_modes

RewardFn = Callable[[Tensor], Tensor]
"""``samples [S, B, T, 2] -> waypoint rewards [S, B, T]``: the reward of a policy's samples (e.g. an env step)."""


def supports(option: EstimatorConfig, num_samples: int, num_modes: int) -> bool:
    """Whether ``option`` can estimate from ``num_samples`` samples per actor: Rao-Blackwell needs a multiple
    of K, and the sample baselines (and normalisation) 2 or more samples per actor (per mode with Rao-Blackwell)."""
    per_group = num_samples // num_modes if option.rao_blackwell_modes else num_samples
    if option.rao_blackwell_modes and num_samples % num_modes:
        return False
    needs_two = option.baseline in ("mean", "leave_one_out") or option.normalize_advantage
    return per_group >= (2 if needs_two else 1)


def draw_samples(
    dist: TrajectoryMixture, num_samples: int, stratified: bool, generator: torch.Generator
) -> tuple[Tensor, Tensor | None]:
    """``(samples [S, ..., T, 2], modes [S] or None)``: ``S / K`` from every mode (``stratified``, for
    Rao-Blackwell) or ``S`` of the mixture, as the training step draws them."""
    if stratified:
        samples = dist.sample_stratified(num_samples // dist.num_modes, generator=generator)
        return samples, stratified_modes(samples.shape[0], dist.num_modes)
    return dist.sample((num_samples,), generator=generator), None


def expected_waypoint_rewards(dist: TrajectoryMixture, rewards: Tensor, stratified: bool) -> Tensor:
    """The sample estimate of ``E[r_t]`` per actor, ``[S, ..., T] -> [..., T]``: the sample mean, or with
    ``stratified`` samples (``S / K`` per mode) ``sum_k p(a^k|x) mean_k(r_t)``, each mode weighted by its
    probability rather than by its equal share of the samples."""
    if not stratified:
        return rewards.mean(0)
    k = dist.num_modes
    per_mode = rewards.view(-1, k, *rewards.shape[1:]).mean(0)  # [K, ..., T]
    weights = dist.mode_probs.detach().expand(*dist.batch_shape, k).movedim(-1, 0)  # [K, ...]
    return (weights.unsqueeze(-1) * per_mode).sum(0)


def mixture_gradient(
    params: list[Tensor],
    samples: Tensor,
    rewards: Tensor,
    option: EstimatorConfig,
    *,
    baseline_value: Tensor | None = None,
    sample_modes: Tensor | None = None,
) -> Tensor:
    """``option``'s estimate of ``grad E[-r]`` w.r.t. the mixture parameters ``params`` (leaves ``logits,
    loc, scale_tril``), flattened ``[P]``; the actors' surrogates are averaged, as in training."""
    dist = TrajectoryMixture(*params, validate_args=False)
    surrogate = policy_gradient_surrogate(
        dist, samples, rewards, option, baseline_value=baseline_value, sample_modes=sample_modes
    )
    return torch.cat([g.reshape(-1) for g in torch.autograd.grad(surrogate, params)])


def _leaves(dist: TrajectoryMixture) -> list[Tensor]:
    return [p.detach().clone().requires_grad_(True) for p in (dist.logits, dist.loc, dist.scale_tril)]


def _generator(seed: int, *stream: int) -> torch.Generator:
    return torch.Generator().manual_seed(hash((seed, *stream)) & (2**62 - 1))  # int tuples hash deterministically


@dataclass(frozen=True)
class ReferenceGradient:
    """What ``gradient_study`` measures bias against: a gradient w.r.t. the mixture parameters (``[P]``,
    flattened ``logits, loc, scale_tril``) with its own noise, and the per-actor expected waypoint rewards
    that the ``"critic"`` options use as ``V(x)``."""

    mean: Tensor  # [P]
    variance_trace: float  # tr Cov of ``mean`` (0 for an exact gradient)
    along_variance: float  # Var of ``mean . u``, u = mean / |mean| (0 for an exact gradient)
    waypoint_reward_mean: Tensor  # [B, T] E[r_t] per actor, independent of the study's samples
    option: EstimatorConfig | None = None  # the option that estimated it (None: exact)
    num_samples: int = 0  # per chunk
    chunks: int = 0


def reference_gradient(
    dist: TrajectoryMixture,
    reward_fn: RewardFn,
    option: EstimatorConfig,
    num_samples: int = 2048,
    chunks: int = 8,
    seed: int = 0,
) -> ReferenceGradient:
    """A many-sample reference: the mean of ``chunks`` estimates by ``option`` (unbiased, not the critic)
    with ``num_samples`` samples per actor each, on seeds apart from the study's.

    Its ``waypoint_reward_mean`` (those samples' estimate of ``E[r_t]`` per actor) is independent of
    the study's samples, so the critic baseline built from it is unbiased: an oracle critic, the best a fitted
    one could do (no critic is trained here).
    """
    if not option.unbiased or option.baseline == "critic":
        raise ValueError(f"the reference needs an unbiased option with a sample baseline (or none), got {option.name}")
    if chunks < 2:
        raise ValueError(f"chunks must be >= 2 (for the reference's standard error), got {chunks}")
    if not supports(option, num_samples, dist.num_modes):
        raise ValueError(f"{option.name} cannot estimate from num_samples={num_samples} (K={dist.num_modes})")
    params = _leaves(dist)
    grads, reward_means = [], []
    for chunk in range(chunks):
        samples, modes = draw_samples(dist, num_samples, option.rao_blackwell_modes, _generator(seed, -1, chunk))
        rewards = reward_fn(samples).detach()
        reward_means.append(expected_waypoint_rewards(dist, rewards, option.rao_blackwell_modes))
        grads.append(mixture_gradient(params, samples, rewards, option, sample_modes=modes).double())
    g = torch.stack(grads)
    mean = g.mean(0)
    u = mean / mean.norm()
    return ReferenceGradient(
        mean=mean,
        variance_trace=float(g.var(0).sum()) / chunks,
        along_variance=float((g @ u).var()) / chunks,
        waypoint_reward_mean=torch.stack(reward_means).mean(0),
        option=option,
        num_samples=num_samples,
        chunks=chunks,
    )


@dataclass(frozen=True)
class GradientStudyRow:
    """One option at one S: the variance, bias and cost of one gradient estimate, each with its standard error.

    ``variance`` is ``tr Cov`` of one estimate w.r.t. the mixture parameters. ``bias`` is the mean
    estimate's error along the reference's direction, relative to the reference's norm,
    ``(E[g] - g_ref) . g_ref / |g_ref|^2`` (the reference's own noise, which inflates ``|g_ref|^2``, is
    subtracted): ``-1/S`` for the plain mean baseline, 0 for an unbiased option. ``seconds`` is process CPU
    time per gradient: drawing the samples, their rewards, the surrogate and its backward.
    """

    option: EstimatorConfig
    num_samples: int
    repeats: int
    variance: float
    variance_se: float
    bias: float
    bias_se: float
    seconds: float
    seconds_se: float

    @property
    def bias_z(self) -> float:
        """The bias in standard errors."""
        return self.bias / self.bias_se if self.bias_se > 0 else float("nan")

    @property
    def cost(self) -> float:
        """Seconds x variance: the variance of a unit of compute (for an unbiased option ~ flat in S once
        the cost grows like S)."""
        return self.seconds * self.variance

    @property
    def cost_se(self) -> float:
        rel = math.hypot(self.seconds_se / self.seconds, self.variance_se / self.variance) if self.variance else 0.0
        return self.cost * rel

    def as_dict(self) -> dict[str, float | int | str | bool]:
        """Plain numbers (for JSON): the fields, ``option`` by name, and the derived columns."""
        out: dict[str, float | int | str | bool] = {"option": self.option.name, "unbiased": self.option.unbiased}
        out.update({f.name: getattr(self, f.name) for f in fields(self) if f.name != "option"})
        out.update(bias_z=self.bias_z, cost=self.cost, cost_se=self.cost_se)
        return out


def _summarise(
    option: EstimatorConfig, num_samples: int, grads: Tensor, seconds: Tensor, reference: ReferenceGradient
) -> GradientStudyRow:
    r = grads.shape[0]
    mean = grads.mean(0)
    spread = (grads - mean).square().sum(1) * (r / (r - 1))  # its mean is the unbiased tr Cov
    ref = reference.mean.to(grads.dtype)
    ref_sq = ref.square().sum()
    along = grads @ (ref / ref_sq.sqrt())
    bias = ((mean - ref) @ ref + reference.variance_trace) / ref_sq
    bias_se = torch.sqrt(along.var() / r + reference.along_variance) / ref_sq.sqrt()
    return GradientStudyRow(
        option=option,
        num_samples=num_samples,
        repeats=r,
        variance=float(spread.mean()),
        variance_se=float(spread.std() / r**0.5),
        bias=float(bias),
        bias_se=float(bias_se),
        seconds=float(seconds.mean()),
        seconds_se=float(seconds.std() / r**0.5),
    )


def gradient_study(
    dist: TrajectoryMixture,
    reward_fn: RewardFn,
    options: list[EstimatorConfig],
    sample_sizes: list[int],
    reference: ReferenceGradient,
    repeats: int = 16,
    seed: int = 0,
) -> list[GradientStudyRow]:
    """Variance, bias and CPU time of each option's gradient of ``E[-r]`` w.r.t. the mixture parameters of
    ``dist`` (the policy's one forward on a batch), for every S in ``sample_sizes``: ``repeats`` estimates each.

    The estimates are taken w.r.t. the mixture parameters, not the network weights: the options differ only
    in how they map samples and rewards to this gradient, and the weights' gradient is its product with the
    same Jacobian for every option. Options at one S share their draws (common random numbers, seeded per
    S and repeat; stratified draws for the Rao-Blackwell options), which sharpens their comparison; an
    ``(option, S)`` the option cannot use (``supports``) is left out. ``"critic"`` options use
    ``reference.waypoint_reward_mean`` as the critic's ``V(x)``.
    """
    if repeats < 2:
        raise ValueError(f"repeats must be >= 2 (for a variance), got {repeats}")
    if reference.mean.numel() != sum(p.numel() for p in (dist.logits, dist.loc, dist.scale_tril)):
        raise ValueError("the reference gradient is not over this distribution's mixture parameters")
    params = _leaves(dist)
    rows = []
    for s in sample_sizes:
        for stratified in (False, True):
            group = [o for o in options if o.rao_blackwell_modes == stratified and supports(o, s, dist.num_modes)]
            grads: dict[int, list[Tensor]] = {i: [] for i in range(len(group))}
            seconds: dict[int, list[float]] = {i: [] for i in range(len(group))}
            for rep in range(repeats if group else 0):
                start = time.process_time()
                samples, modes = draw_samples(dist, s, stratified, _generator(seed, s, rep, int(stratified)))
                rewards = reward_fn(samples).detach()
                drawn = time.process_time() - start
                for i, option in enumerate(group):
                    start = time.process_time()
                    critic = reference.waypoint_reward_mean if option.baseline == "critic" else None
                    g = mixture_gradient(params, samples, rewards, option, baseline_value=critic, sample_modes=modes)
                    seconds[i].append(drawn + time.process_time() - start)
                    grads[i].append(g.double())
            for i, option in enumerate(group):
                rows.append(_summarise(option, s, torch.stack(grads[i]), torch.tensor(seconds[i]), reference))
    return rows
