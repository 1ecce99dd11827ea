"""A policy with a closed-form prior gradient, to check and compare the REINFORCE estimators.

The toy: a ``TrajectoryMixture`` policy (K modes, T waypoints) and an indicator reward per waypoint, a stand-in
for "inside the reachable lanes":

- ``"halfplane"``: ``r_t(y_t) = 1[n_t . y_t > c_t]``, full covariance. ``n_t . y_t`` is normal under each mode, so
  ``E[sum_t r_t] = sum_k p(a^k) sum_t Phi((n_t . mu_t^k - c_t) / sqrt(n_t^T Sigma_t^k n_t))``.
- ``"box"``: ``r_t(y_t) = 1[y_t in [lo_t, hi_t]]``, diagonal covariance, so ``E[r_t | k]`` is a product of two
  differences of normal cdfs.

The exact gradient of ``E[-r]`` is autograd through that expression; an estimator's replicates are drawn in one
batched call (each replicate is one "actor" with its own copy of the parameters).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor
from torch.special import ndtr

from rl_prior.distributions import TrajectoryMixture
from rl_prior.objectives.estimators import EstimatorConfig, policy_gradient_surrogate, stratified_modes


def all_options() -> list[EstimatorConfig]:
    """Every estimator x baseline x Rao-Blackwell combination, plus normalisation on the common default (the
    study's own ``num_samples`` argument sets S; the options' ``num_samples`` is not read)."""
    opts = [
        EstimatorConfig(kind=e, baseline=b, rao_blackwell_modes=rb)
        for rb in (False, True)
        for e in ("trajectory", "waypoint")
        for b in ("none", "mean", "leave_one_out", "critic")
    ]
    return opts + [EstimatorConfig(kind="waypoint", baseline="leave_one_out", normalize_advantage=True)]


@dataclass
class IndicatorToy:
    """Parameters of the toy policy, and the reward region; see the module docstring."""

    reward: str = "halfplane"
    num_modes: int = 2
    num_waypoints: int = 3
    seed: int = 0
    params: dict[str, Tensor] = field(init=False)
    region: dict[str, Tensor] = field(init=False)

    def __post_init__(self) -> None:
        if self.reward not in ("halfplane", "box"):
            raise ValueError(f"IndicatorToy: reward must be 'halfplane' or 'box', got {self.reward!r}")
        g = torch.Generator().manual_seed(self.seed)
        k, t = self.num_modes, self.num_waypoints
        dt = torch.float64
        self.params = {
            "logits": 0.5 * torch.randn(k, generator=g, dtype=dt),
            "loc": torch.randn(k, t, 2, generator=g, dtype=dt),
            "log_sigma": -0.3 + 0.3 * torch.randn(k, t, 2, generator=g, dtype=dt),
        }
        if self.reward == "halfplane":
            self.params["tril_offdiag"] = 0.3 * torch.randn(k, t, generator=g, dtype=dt)
            angle = 2 * torch.pi * torch.rand(t, generator=g, dtype=dt)
            self.region = {
                "normal": torch.stack([torch.cos(angle), torch.sin(angle)], -1),
                "offset": 0.3 * torch.randn(t, generator=g, dtype=dt),
            }
        else:
            centre = 0.5 * torch.randn(t, 2, generator=g, dtype=dt)
            self.region = {"lo": centre - 1.0, "hi": centre + 1.0}

    def scale_tril(self, p: dict[str, Tensor]) -> Tensor:
        sigma = torch.exp(p["log_sigma"])
        off = p.get("tril_offdiag", torch.zeros_like(sigma[..., 0]))
        zero = torch.zeros_like(off)
        return torch.stack([torch.stack([sigma[..., 0], zero], -1), torch.stack([off, sigma[..., 1]], -1)], -2)

    def distribution(self, p: dict[str, Tensor]) -> TrajectoryMixture:
        return TrajectoryMixture(p["logits"], p["loc"], self.scale_tril(p), validate_args=False)

    def waypoint_rewards(self, y: Tensor) -> Tensor:
        """``r_t(y_t)`` in {0, 1}, ``[..., T, 2] -> [..., T]``."""
        if self.reward == "halfplane":
            return ((y * self.region["normal"]).sum(-1) > self.region["offset"]).to(y.dtype)
        inside = (y >= self.region["lo"]) & (y <= self.region["hi"])
        return inside.all(-1).to(y.dtype)

    def expected_waypoint_rewards(self, p: dict[str, Tensor]) -> Tensor:
        """Closed-form ``E[r_t]`` per waypoint, ``[..., T]``."""
        dist = self.distribution(p)
        if self.reward == "halfplane":
            return self.mixture_expected_waypoint_rewards(dist)
        sigma = torch.exp(p["log_sigma"])
        lo = (self.region["lo"] - dist.loc) / sigma
        hi = (self.region["hi"] - dist.loc) / sigma
        per_mode = (ndtr(hi) - ndtr(lo)).prod(-1)
        return (dist.mode_probs.unsqueeze(-1) * per_mode).sum(-2)

    def mixture_expected_waypoint_rewards(self, dist: TrajectoryMixture) -> Tensor:
        """The half-plane toy's closed-form ``E[r_t]`` from any mixture's parameters, ``[..., T]``:
        ``sum_k p(a^k) Phi((n_t . mu_t^k - c_t) / |A_t^k^T n_t|)``."""
        if self.reward != "halfplane":
            raise ValueError(f"the closed form from a mixture's parameters is the halfplane toy's, got {self.reward!r}")
        n = self.region["normal"]
        mean = (dist.loc * n).sum(-1)  # [..., K, T]
        an = (dist.scale_tril.transpose(-1, -2) @ n.unsqueeze(-1)).squeeze(-1)  # A^T n
        z = (mean - self.region["offset"]) / torch.linalg.vector_norm(an, dim=-1)
        return (dist.mode_probs.unsqueeze(-1) * ndtr(z)).sum(-2)

    def exact_gradient(self) -> Tensor:
        """``grad E[-sum_t r_t]`` w.r.t. all parameters, flattened (order of ``self.params``)."""
        p = {k: v.clone().requires_grad_(True) for k, v in self.params.items()}
        (-self.expected_waypoint_rewards(p).sum()).backward()
        return torch.cat([p[k].grad.reshape(-1) for k in self.params])

    def exact_mixture_gradient(self) -> Tensor:
        """``grad E[-sum_t r_t]`` w.r.t. the mixture parameters ``logits, loc, scale_tril``, flattened (what
        ``rl_prior.studies.gradient.gradient_study`` estimates); the half-plane toy only, whose closed form
        reads the full ``scale_tril`` (the box's reads its diagonal alone)."""
        if self.reward != "halfplane":
            raise ValueError(f"exact_mixture_gradient: the halfplane toy only, got reward={self.reward!r}")
        dist = self.distribution(self.params)
        leaves = [x.detach().clone().requires_grad_(True) for x in (dist.logits, dist.loc, dist.scale_tril)]
        logits, loc, tril = leaves  # the densities read the lower triangle only: so does the exact gradient
        expected = self.mixture_expected_waypoint_rewards(
            TrajectoryMixture(logits, loc, tril.tril(), validate_args=False)
        )
        return torch.cat([g.reshape(-1) for g in torch.autograd.grad(-expected.sum(), leaves)])

    def estimate_gradients(self, option: EstimatorConfig, num_samples: int, replicates: int, seed: int) -> Tensor:
        """``[replicates, P]`` independent estimates of ``grad E[-sum_t r_t]`` with ``option``.

        The ``"critic"`` baseline uses the exact ``E[r_t]`` (a perfectly fitted critic), detached.
        """
        torch.manual_seed(seed)
        p = {k: v.expand(replicates, *v.shape).clone().requires_grad_(True) for k, v in self.params.items()}
        dist = self.distribution(p)
        modes = None
        if option.rao_blackwell_modes:
            samples = dist.sample_stratified(num_samples // self.num_modes)
            modes = stratified_modes(samples.shape[0], self.num_modes)
        else:
            samples = dist.sample((num_samples,))
        baseline_value = None
        if option.baseline == "critic":
            with torch.no_grad():
                baseline_value = self.expected_waypoint_rewards(self.params).expand(replicates, -1)
        surrogate = policy_gradient_surrogate(
            dist, samples, self.waypoint_rewards(samples), option, baseline_value=baseline_value, sample_modes=modes
        )
        surrogate.backward()
        # the surrogate is the mean over replicates: undo the 1/R
        return torch.cat([p[k].grad.reshape(replicates, -1) for k in self.params], dim=1) * replicates


@dataclass(frozen=True)
class EstimatorStats:
    """Bias and variance of one option's estimates against the exact gradient."""

    option: EstimatorConfig
    mean: Tensor  # [P]
    standard_error: Tensor  # [P]
    variance_trace: float  # trace of the covariance of one estimate
    exact: Tensor  # [P]
    along_exact_z: float  # z-score of the bias projected on the exact gradient's direction


def estimator_stats(
    toy: IndicatorToy, option: EstimatorConfig, num_samples: int = 48, replicates: int = 4000, seed: int = 0
) -> tuple[EstimatorStats, Tensor]:
    """Replicate ``option`` and summarise; returns the stats and the raw ``[replicates, P]`` estimates."""
    est = toy.estimate_gradients(option, num_samples, replicates, seed)
    exact = toy.exact_gradient()
    u = exact / exact.norm()
    proj = est @ u
    stats = EstimatorStats(
        option=option,
        mean=est.mean(0),
        standard_error=est.std(0) / replicates**0.5,
        variance_trace=float(est.var(0).sum()),
        exact=exact,
        along_exact_z=float((proj.mean() - exact @ u) / (proj.std() / replicates**0.5)),
    )
    return stats, est


def variance_study(
    reward: str = "halfplane",
    num_modes: int = 16,
    num_waypoints: int = 11,
    num_samples: int = 50,
    replicates: int = 2000,
    seed: int = 0,
) -> str:
    """Every option's gradient variance (ratio against plain trajectory REINFORCE) and bias, as a Markdown table.

    Rao-Blackwell rows use the largest multiple of K not above ``num_samples``.
    """
    toy = IndicatorToy(reward=reward, num_modes=num_modes, num_waypoints=num_waypoints, seed=seed)
    rb_samples = max(num_modes, (num_samples // num_modes) * num_modes)
    rows = []
    for option in all_options():
        s = rb_samples if option.rao_blackwell_modes else num_samples
        stats, _ = estimator_stats(toy, option, num_samples=s, replicates=replicates, seed=seed + 1)
        rows.append((option, s, stats))
    reference = rows[0][2].variance_trace
    lines = [
        f"toy={reward} K={num_modes} T={num_waypoints} replicates={replicates} "
        f"|exact gradient|={rows[0][2].exact.norm():.4f}",
        "",
        "| estimator / baseline | S | variance | reduction | bias z | unbiased by design |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for option, s, st in rows:
        lines.append(
            f"| {option.name} | {s} | {st.variance_trace:.4f} | {reference / st.variance_trace:.1f}x "
            f"| {st.along_exact_z:+.2f} | {'yes' if option.unbiased else 'no (documented)'} |"
        )
    best = max((r for r in rows if r[0].unbiased), key=lambda r: reference / r[2].variance_trace)
    lines += [
        "",
        f"best unbiased: {best[0].name}: {reference / best[2].variance_trace:.1f}x lower variance, "
        f"bias {best[2].along_exact_z:+.2f} standard errors",
    ]
    return "\n".join(lines)
