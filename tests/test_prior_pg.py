"""The REINFORCE estimators against the closed-form gradient of the indicator toy.

Statistical checks, fixed seeds, 4000 replicates of S = 48 samples. Tolerances:
- unbiased options: the bias projected on the exact gradient's direction within 3 standard errors, and every
  coordinate within 4 standard errors (about 30 coordinates x 17 options: 4 SE keeps the family-wise false
  alarm rate near 1% where 3 SE would be near 75%);
- the plain mean baseline is biased by exactly (S-1)/S: rescaled by S/(S-1) it passes the same checks, and
  unscaled it fails the projected check;
- variance factors: each option's trace of the estimate's covariance against plain trajectory REINFORCE; the
  stated factors are about half of what these seeds measure (see BENCHMARKS.md), so they hold across seeds.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import ValueOperator

from rl_prior import keys
from rl_prior.distributions import TrajectoryMixture
from rl_prior.estimator_study import EstimatorOption, IndicatorToy, all_options, estimator_stats
from rl_prior.objectives import (
    EstimatorConfig,
    MTPLoss,
    PriorForecastObjective,
    PriorPolicyGradientLoss,
    policy_gradient_surrogate,
    total_loss,
)

S, R = 48, 4000
TOYS = {name: IndicatorToy(reward=name, num_modes=2, num_waypoints=3, seed=0) for name in ("halfplane", "box")}


@pytest.fixture(scope="module")
def stats():
    cache = {}

    def get(toy_name: str, option: EstimatorOption):
        key = (toy_name, option)
        if key not in cache:
            cache[key] = estimator_stats(TOYS[toy_name], option, num_samples=S, replicates=R, seed=1)
        return cache[key]

    return get


def assert_unbiased(mean, se, exact, est):
    u = exact / exact.norm()
    proj = est @ u
    z_proj = (proj.mean() - exact @ u) / (proj.std() / R**0.5)
    assert abs(z_proj) < 3, f"bias along the exact gradient: {z_proj:.2f} standard errors"
    ok = se > 0
    z = (mean - exact)[ok] / se[ok]
    assert z.abs().max() < 4, f"max per-coordinate bias {z.abs().max():.2f} standard errors"
    assert torch.allclose(mean[~ok], exact[~ok], atol=1e-9)


@pytest.mark.parametrize("toy_name", list(TOYS))
@pytest.mark.parametrize("option", [o for o in all_options() if o.unbiased], ids=lambda o: o.name)
def test_unbiased_against_closed_form(stats, toy_name, option):
    st, est = stats(toy_name, option)
    assert_unbiased(st.mean, st.standard_error, st.exact, est)


@pytest.mark.parametrize("toy_name", list(TOYS))
@pytest.mark.parametrize(
    "option", [o for o in all_options() if o.baseline == "mean" and not o.normalize_advantage], ids=lambda o: o.name
)
def test_mean_baseline_is_biased_by_exactly_s_minus_one_over_s(stats, toy_name, option):
    st, est = stats(toy_name, option)
    n = S // 2 if option.rao_blackwell_modes else S  # with Rao-Blackwell the mean is taken within each mode
    # the mode-weight part of the Rao-Blackwell estimator has no baseline: only the rest is shrunk
    if option.rao_blackwell_modes:
        est = est.clone()
        est[:, 2:] *= n / (n - 1)
    else:
        est = est * n / (n - 1)
    assert_unbiased(est.mean(0), est.std(0) / R**0.5, st.exact, est)
    assert st.along_exact_z < -3, "uncorrected, the mean baseline shrinks the gradient (bias against it)"


def test_normalized_advantage_is_biased_and_documented(stats):
    opt = EstimatorOption("waypoint", "leave_one_out", normalize_advantage=True)
    assert not opt.unbiased
    st, _ = stats("halfplane", opt)
    assert abs(st.along_exact_z) > 10  # rescales each actor's gradient: not an estimate of the gradient


VARIANCE_FACTORS = [  # (option, reference, stated minimum factor of variance reduction)
    (EstimatorOption("trajectory", "leave_one_out"), EstimatorOption("trajectory", "none"), 1.3),
    (EstimatorOption("trajectory", "critic"), EstimatorOption("trajectory", "none"), 1.3),
    (EstimatorOption("waypoint", "none"), EstimatorOption("trajectory", "none"), 3.0),
    (EstimatorOption("waypoint", "leave_one_out"), EstimatorOption("trajectory", "none"), 4.0),
    (EstimatorOption("waypoint", "leave_one_out"), EstimatorOption("waypoint", "none"), 1.1),
    (EstimatorOption("waypoint", "critic"), EstimatorOption("waypoint", "none"), 1.1),
]


@pytest.mark.parametrize("toy_name", list(TOYS))
@pytest.mark.parametrize("option,reference,factor", VARIANCE_FACTORS, ids=lambda x: getattr(x, "name", str(x)))
def test_variance_reduction_factor(stats, toy_name, option, reference, factor):
    ratio = stats(toy_name, reference)[0].variance_trace / stats(toy_name, option)[0].variance_trace
    assert ratio > factor, f"{option.name} reduces variance {ratio:.2f}x vs {reference.name}, stated >= {factor}x"


@pytest.mark.parametrize("toy_name", list(TOYS))
def test_rao_blackwell_reduces_mode_weight_gradient_variance(stats, toy_name):
    """The exact mode-weight term: the logits' gradient variance drops >= 2x (measured 6.5x / 2.9x)."""
    _, plain = stats(toy_name, EstimatorOption("trajectory", "none"))
    _, rb = stats(toy_name, EstimatorOption("trajectory", "none", rao_blackwell_modes=True))
    k = TOYS[toy_name].num_modes
    assert plain[:, :k].var(0).sum() / rb[:, :k].var(0).sum() > 2.0


# ---------------------------------------------------------------------------------------------- the pure function


def simple_dist(b=3, k=2, t=4):
    g = torch.Generator().manual_seed(0)
    return TrajectoryMixture.from_raw(torch.randn(b, k, generator=g), torch.randn(b, k, t, 5, generator=g))


def test_surrogate_bad_input():
    d = simple_dist()
    y = d.sample((8,))
    r = torch.zeros(8, 3, 4)
    with pytest.raises(ValueError, match="samples must be"):
        policy_gradient_surrogate(d, y[..., :3, :], r)
    with pytest.raises(ValueError, match="waypoint_rewards must be"):
        policy_gradient_surrogate(d, y, r[..., :3])
    with pytest.raises(ValueError, match="non-finite"):
        policy_gradient_surrogate(d, y, torch.full_like(r, float("nan")))
    with pytest.raises(ValueError, match="unknown estimator"):
        policy_gradient_surrogate(d, y, r, estimator="bogus")
    with pytest.raises(ValueError, match="unknown baseline"):
        policy_gradient_surrogate(d, y, r, baseline="bogus")
    with pytest.raises(ValueError, match="needs baseline_value"):
        policy_gradient_surrogate(d, y, r, baseline="critic")
    with pytest.raises(ValueError, match="multiple of K"):
        policy_gradient_surrogate(d, d.sample((7,)), torch.zeros(7, 3, 4), rao_blackwell_modes=True)
    with pytest.raises(ValueError, match="at least 2 samples"):
        policy_gradient_surrogate(d, d.sample((1,)), torch.zeros(1, 3, 4), baseline="leave_one_out")


def test_leave_one_out_equals_rescaled_mean_baseline():
    d = simple_dist()
    loc = d.loc.clone().requires_grad_(True)
    d = TrajectoryMixture(d.logits, loc, d.scale_tril)
    y = d.sample((10,))
    r = torch.rand(10, 3, 4)
    (g_mean,) = torch.autograd.grad(policy_gradient_surrogate(d, y, r, baseline="mean"), loc)
    (g_loo,) = torch.autograd.grad(policy_gradient_surrogate(d, y, r, baseline="leave_one_out"), loc)
    assert torch.allclose(g_loo, g_mean * 10 / 9, atol=1e-5)


def test_constant_reward_has_zero_gradient_with_baseline():
    d = simple_dist()
    loc = d.loc.clone().requires_grad_(True)
    d = TrajectoryMixture(d.logits, loc, d.scale_tril)
    y = d.sample((6,))
    (g,) = torch.autograd.grad(policy_gradient_surrogate(d, y, torch.ones(6, 3, 4), baseline="leave_one_out"), loc)
    assert g.abs().max() < 1e-6


# ---------------------------------------------------------------------------------------------- the loss modules


class HalfPlaneReward:
    """r_t = 1 if the waypoint's x > 0 (a stand-in for "inside"), the env's reward-callable signature."""

    def __call__(self, waypoints, sample):
        return (waypoints[..., 0] > 0).to(waypoints.dtype)


def policy_and_batch(b=32, k=4, t=5, hidden=32):
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(6, hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, k + k * t * 5))

    class Head(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.net = net

        def forward(self, x):
            out = self.net(x)
            d = TrajectoryMixture.from_raw(out[..., :k], out[..., k:].view(*x.shape[:-1], k, t, 5))
            return d.logits, d.loc, d.scale_tril

    policy = TensorDictModule(Head(), in_keys=[keys.HISTORY], out_keys=list(keys.MIXTURE_PARAMS))
    td = TensorDict(
        {
            keys.HISTORY: torch.randn(b, 6),
            keys.FUTURE: torch.cumsum(torch.ones(b, t, 2), 1),
            keys.FUTURE_VALID: torch.ones(b, t, dtype=torch.bool),
        },
        [b],
    )
    return policy, td


def test_prior_loss_raises_expected_reward_under_training():
    policy, td = policy_and_batch()
    prior = PriorPolicyGradientLoss(HalfPlaneReward(), EstimatorConfig(num_samples=16), gamma=1.0)
    objective = PriorForecastObjective(policy, prior=prior)
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    first = None
    for _ in range(60):
        out = objective(td.clone())
        first = out["reward_mean"].item() if first is None else first
        opt.zero_grad()
        total_loss(out).backward()
        opt.step()
    assert out["reward_mean"].item() > first + 1.0  # out of T = 5 reachable waypoints


def test_combined_objective_terms_and_critic():
    policy, td = policy_and_batch()
    critic = ValueOperator(
        torch.nn.Sequential(torch.nn.Linear(6, 32), torch.nn.Tanh(), torch.nn.Linear(32, 5)), in_keys=[keys.HISTORY]
    )
    prior = PriorPolicyGradientLoss(
        HalfPlaneReward(), EstimatorConfig(num_samples=16, baseline="critic"), gamma=0.1, critic=critic
    )
    objective = PriorForecastObjective(policy, mtp=MTPLoss(beta=0.1), prior=prior)
    out = objective(td.clone())
    assert {"loss_symmetric", "loss_prior", "loss_value"} <= set(out.keys())
    opt = torch.optim.Adam(critic.parameters(), lr=1e-2)
    first = out["loss_value"].item()
    for _ in range(100):
        out = objective(td.clone())
        opt.zero_grad()
        out["loss_value"].backward()
        opt.step()
    assert out["loss_value"].item() < 0.5 * first
    with pytest.raises(ValueError, match="needs a critic"):
        PriorPolicyGradientLoss(HalfPlaneReward(), EstimatorConfig(baseline="critic"))


def test_one_policy_forward_whatever_s():
    policy, td = policy_and_batch()
    calls = []
    policy.module.register_forward_hook(lambda *a: calls.append(1))
    for s in (4, 64):
        calls.clear()
        objective = PriorForecastObjective(
            policy, MTPLoss(), PriorPolicyGradientLoss(HalfPlaneReward(), EstimatorConfig(s))
        )
        objective(td.clone())
        assert len(calls) == 1


def test_prior_loss_takes_rewards_from_the_environment_step():
    """The env path (``env.step`` on [S, B] stride-0 views) and the reward-callable path agree exactly."""
    from envs import PriorForecastEnv
    from rl_prior.rewards import ReachableLanesReward
    from tests.lane_samples import GRID, two_lane_samples

    sample = two_lane_samples(T=6)
    env = PriorForecastEnv(sample, T=6, grid=GRID)
    td = env.reset(sample)
    b, k = sample.batch_size[0], 3
    td.set(keys.LOGITS, torch.zeros(b, k))
    td.set(keys.LOC, sample[keys.FUTURE].unsqueeze(1).expand(b, k, 6, 2) + torch.tensor([0.0, 1.0]))
    td.set(keys.SCALE_TRIL, torch.eye(2).expand(b, k, 6, 2, 2) * 2.0)
    dist = TrajectoryMixture(td[keys.LOGITS], td[keys.LOC], td[keys.SCALE_TRIL])
    samples = dist.sample((20,))
    via_env = PriorPolicyGradientLoss(env).waypoint_rewards(td, samples)
    via_fn = PriorPolicyGradientLoss(ReachableLanesReward(GRID)).waypoint_rewards(td, samples)
    assert via_env.shape == (20, b, 6)
    assert torch.equal(via_env, via_fn)
    assert (via_env != 0).any()


@pytest.mark.parametrize(
    "option",
    [
        EstimatorOption("trajectory", "none"),
        EstimatorOption("waypoint", "leave_one_out"),
        EstimatorOption("waypoint", "leave_one_out", rao_blackwell_modes=True),
    ],
    ids=lambda o: o.name,
)
def test_split_half_variance_estimates_the_replicate_variance(option):
    """The logged ``estimator_variance`` (two halves of one batch's samples) against the trace of the covariance
    over independent replicates, w.r.t. the mixture parameters; within 15 % (R = 3000 replicates)."""
    from rl_prior.objectives.prior_pg import split_half_variance

    toy = IndicatorToy(reward="halfplane", num_modes=2, num_waypoints=3, seed=0)
    r, s = 3000, 48
    base = toy.distribution(toy.params)
    params = [
        x.detach().expand(r, *x.shape).clone().requires_grad_(True) for x in (base.logits, base.loc, base.scale_tril)
    ]
    dist = TrajectoryMixture(*params, validate_args=False)
    options = {
        "estimator": option.estimator,
        "baseline": option.baseline,
        "rao_blackwell_modes": option.rao_blackwell_modes,
        "normalize_advantage": False,
        "baseline_value": None,
    }

    def draw():
        return dist.sample_stratified(s // 2) if option.rao_blackwell_modes else dist.sample((s,))

    torch.manual_seed(0)
    samples = draw()
    estimate = split_half_variance(dist, samples, toy.waypoint_rewards(samples), options) * r  # per actor
    torch.manual_seed(1)
    samples = draw()
    g = torch.autograd.grad(policy_gradient_surrogate(dist, samples, toy.waypoint_rewards(samples), **options), params)
    per_actor = torch.cat([x.reshape(r, -1) for x in g], 1) * r
    replicate = per_actor.var(0).sum()
    assert abs(estimate / replicate - 1) < 0.15, (float(estimate), float(replicate))
