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

from envs import PriorForecastEnv, broadcast_to_samples
from rl_prior import keys
from rl_prior.distributions import TrajectoryMixture
from rl_prior.objectives import (
    EstimatorConfig,
    MTPLoss,
    PriorForecastObjective,
    PriorPolicyGradientLoss,
    policy_gradient_surrogate,
    split_half_variance,
    stratified_modes,
    total_loss,
)
from rl_prior.studies.estimator_toy import IndicatorToy, all_options, estimator_stats
from rl_prior.training.distributed import DistInfo
from rl_prior.training.loop import normalised_terms, step_losses

S, R = 48, 4000
TOYS = {name: IndicatorToy(reward=name, num_modes=2, num_waypoints=3, seed=0) for name in ("halfplane", "box")}


@pytest.fixture(scope="module")
def stats():
    cache = {}

    def get(toy_name: str, option: EstimatorConfig):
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
    opt = EstimatorConfig(kind="waypoint", baseline="leave_one_out", normalize_advantage=True)
    assert not opt.unbiased
    st, _ = stats("halfplane", opt)
    assert abs(st.along_exact_z) > 10  # rescales each actor's gradient: not an estimate of the gradient


VARIANCE_FACTORS = [  # (option, reference, stated minimum factor of variance reduction)
    (
        EstimatorConfig(kind="trajectory", baseline="leave_one_out"),
        EstimatorConfig(kind="trajectory", baseline="none"),
        1.3,
    ),
    (
        EstimatorConfig(kind="trajectory", baseline="critic"),
        EstimatorConfig(kind="trajectory", baseline="none"),
        1.3,
    ),
    (
        EstimatorConfig(kind="waypoint", baseline="none"),
        EstimatorConfig(kind="trajectory", baseline="none"),
        3.0,
    ),
    (
        EstimatorConfig(kind="waypoint", baseline="leave_one_out"),
        EstimatorConfig(kind="trajectory", baseline="none"),
        4.0,
    ),
    (
        EstimatorConfig(kind="waypoint", baseline="leave_one_out"),
        EstimatorConfig(kind="waypoint", baseline="none"),
        1.1,
    ),
    (
        EstimatorConfig(kind="waypoint", baseline="critic"),
        EstimatorConfig(kind="waypoint", baseline="none"),
        1.1,
    ),
]


@pytest.mark.parametrize("toy_name", list(TOYS))
@pytest.mark.parametrize("option,reference,factor", VARIANCE_FACTORS, ids=lambda x: getattr(x, "name", str(x)))
def test_variance_reduction_factor(stats, toy_name, option, reference, factor):
    ratio = stats(toy_name, reference)[0].variance_trace / stats(toy_name, option)[0].variance_trace
    assert ratio > factor, f"{option.name} reduces variance {ratio:.2f}x vs {reference.name}, stated >= {factor}x"


@pytest.mark.parametrize("toy_name", list(TOYS))
def test_rao_blackwell_reduces_mode_weight_gradient_variance(stats, toy_name):
    """The exact mode-weight term: the logits' gradient variance drops >= 2x (measured 6.5x / 2.9x)."""
    _, plain = stats(toy_name, EstimatorConfig(kind="trajectory", baseline="none"))
    _, rb = stats(toy_name, EstimatorConfig(kind="trajectory", baseline="none", rao_blackwell_modes=True))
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
        EstimatorConfig(kind="bogus")
    with pytest.raises(ValueError, match="unknown baseline"):
        EstimatorConfig(baseline="bogus")
    with pytest.raises(ValueError, match="needs baseline_value"):
        policy_gradient_surrogate(d, y, r, EstimatorConfig(baseline="critic"))
    rb = EstimatorConfig(rao_blackwell_modes=True)
    with pytest.raises(ValueError, match="multiple of K"):
        policy_gradient_surrogate(d, d.sample((7,)), torch.zeros(7, 3, 4), rb, sample_modes=stratified_modes(7, 2))
    with pytest.raises(ValueError, match="at least 2 samples"):
        policy_gradient_surrogate(d, d.sample((1,)), torch.zeros(1, 3, 4), EstimatorConfig(baseline="leave_one_out"))


def test_normalize_advantage_with_one_sample_is_refused_not_nan():
    d = simple_dist()
    with pytest.raises(ValueError, match="normalize_advantage .* num_samples >= 2"):
        EstimatorConfig(num_samples=1, baseline="none", normalize_advantage=True)
    one = EstimatorConfig(baseline="none", normalize_advantage=True)  # S is what the samples say
    with pytest.raises(ValueError, match="normalize_advantage needs at least 2 samples"):
        policy_gradient_surrogate(d, d.sample((1,)), torch.ones(1, 3, 4), one)
    # per mode with Rao-Blackwell: S = K = 2 is one sample per mode
    rb = EstimatorConfig(baseline="none", normalize_advantage=True, rao_blackwell_modes=True)
    y = d.sample_stratified(1)
    with pytest.raises(ValueError, match="normalize_advantage needs at least 2 samples"):
        policy_gradient_surrogate(d, y, torch.ones(2, 3, 4), rb, sample_modes=stratified_modes(2, 2))


def test_rao_blackwell_rejects_samples_that_are_not_stratified():
    d = simple_dist()
    rb = EstimatorConfig(rao_blackwell_modes=True)
    y, r = d.sample_stratified(4), torch.rand(8, 3, 4)
    policy_gradient_surrogate(d, y, r, rb, sample_modes=stratified_modes(8, 2))  # accepted
    with pytest.raises(ValueError, match="needs sample_modes"):
        policy_gradient_surrogate(d, y, r, rb)
    # mixture samples: their modes follow p(a|x), not s % K
    u, eps = d.draw_noise((8,))
    with pytest.raises(ValueError, match="needs stratified samples"):
        policy_gradient_surrogate(d, d.sample_from_noise(u, eps), r, rb, sample_modes=d.modes_from_uniform(u))


def test_leave_one_out_equals_rescaled_mean_baseline():
    d = simple_dist()
    loc = d.loc.clone().requires_grad_(True)
    d = TrajectoryMixture(d.logits, loc, d.scale_tril)
    y = d.sample((10,))
    r = torch.rand(10, 3, 4)
    (g_mean,) = torch.autograd.grad(policy_gradient_surrogate(d, y, r, EstimatorConfig(baseline="mean")), loc)
    (g_loo,) = torch.autograd.grad(policy_gradient_surrogate(d, y, r, EstimatorConfig(baseline="leave_one_out")), loc)
    assert torch.allclose(g_loo, g_mean * 10 / 9, atol=1e-5)


def test_constant_reward_has_zero_gradient_with_baseline():
    d = simple_dist()
    loc = d.loc.clone().requires_grad_(True)
    d = TrajectoryMixture(d.logits, loc, d.scale_tril)
    y = d.sample((6,))
    (g,) = torch.autograd.grad(policy_gradient_surrogate(d, y, torch.ones(6, 3, 4), EstimatorConfig()), loc)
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
    return policy, td, PriorForecastEnv(td, T=t, reward=HalfPlaneReward())


def mixture_samples(s: int):
    """The loop's sampler slot: ``s`` samples of the mixture (the modes are read only by Rao-Blackwell)."""

    def sample(dist: TrajectoryMixture) -> tuple[torch.Tensor, torch.Tensor]:
        return dist.sample((s,)), torch.zeros(s, *dist.batch_shape, dtype=torch.long)

    return sample


def test_prior_loss_raises_expected_reward_under_training():
    policy, td, env = policy_and_batch()
    objective = PriorForecastObjective(prior=PriorPolicyGradientLoss(EstimatorConfig(num_samples=16), gamma=1.0))
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    first = None
    for _ in range(60):
        out, _, _ = step_losses(td, env, policy, objective, mixture_samples(16))
        first = out["reward_mean"].item() if first is None else first
        opt.zero_grad()
        total_loss(out).backward()
        opt.step()
    assert out["reward_mean"].item() > first + 1.0  # out of T = 5 reachable waypoints


def test_combined_objective_terms_and_critic():
    policy, td, env = policy_and_batch()
    critic = ValueOperator(
        torch.nn.Sequential(torch.nn.Linear(6, 32), torch.nn.Tanh(), torch.nn.Linear(32, 5)), in_keys=[keys.HISTORY]
    )
    prior = PriorPolicyGradientLoss(EstimatorConfig(num_samples=16, baseline="critic"), gamma=0.1, critic=critic)
    objective = PriorForecastObjective(mtp=MTPLoss(beta=0.1), prior=prior)
    out, _, _ = step_losses(td, env, policy, objective, mixture_samples(16))
    assert {"loss_symmetric", "loss_prior", "loss_value"} <= set(out.keys())
    opt = torch.optim.Adam(critic.parameters(), lr=1e-2)
    first = out["loss_value"].item()
    for _ in range(100):
        out, _, _ = step_losses(td, env, policy, objective, mixture_samples(16))
        opt.zero_grad()
        out["loss_value"].backward()
        opt.step()
    assert out["loss_value"].item() < 0.5 * first
    with pytest.raises(ValueError, match="needs a critic"):
        PriorPolicyGradientLoss(EstimatorConfig(baseline="critic"))
    with pytest.raises(ValueError, match="needs the stepped"):
        objective(policy(env.reset(td)))


def critic_and_objective(reduction: str) -> PriorForecastObjective:
    critic = ValueOperator(torch.nn.Linear(6, 5), in_keys=[keys.HISTORY])
    prior = PriorPolicyGradientLoss(
        EstimatorConfig(num_samples=16, baseline="critic"), gamma=0.1, critic=critic, reduction=reduction
    )
    return PriorForecastObjective(mtp=MTPLoss(beta=0.1, reduction=reduction), prior=prior)


def test_normalised_terms_are_the_mean_losses_whatever_the_reduction():
    """Summed terms divided by the denominators the losses return equal the mean-reduced losses (the MTP term
    over its supervised actors only); mean-reduced terms come with denominator 1 and pass through."""
    policy, td, env = policy_and_batch(b=8)
    td.get(keys.FUTURE_VALID)[:3] = False  # 5 supervised actors of 8: the MTP and prior denominators differ
    summed = critic_and_objective("sum")
    averaged = critic_and_objective("mean")
    averaged.load_state_dict(summed.state_dict())  # the same critic
    torch.manual_seed(0)
    out_sum, _, _ = step_losses(td, env, policy, summed, mixture_samples(16))
    torch.manual_seed(0)
    out_mean, _, _ = step_losses(td, env, policy, averaged, mixture_samples(16))
    assert out_sum["denominator_symmetric"] == 5 and out_sum["denominator_prior"] == 8
    assert out_sum["denominator_value"] == 1 and out_mean["denominator_prior"] == 1
    for out in (out_sum, out_mean):
        terms = normalised_terms(out, DistInfo())
        assert set(terms) == {"loss_symmetric", "loss_prior", "loss_value"}
        for name, value in terms.items():
            torch.testing.assert_close(value, out_mean[name])


def test_normalised_terms_of_an_objective_without_mtp():
    policy, td, env = policy_and_batch(b=8)
    objective = PriorForecastObjective(prior=PriorPolicyGradientLoss(EstimatorConfig(num_samples=16), reduction="sum"))
    out, _, _ = step_losses(td, env, policy, objective, mixture_samples(16))
    assert set(normalised_terms(out, DistInfo())) == {"loss_prior"}
    torch.testing.assert_close(normalised_terms(out, DistInfo())["loss_prior"], out["loss_prior"] / 8)


def test_normalised_terms_reject_a_term_without_its_denominator():
    losses = TensorDict({"loss_prior": torch.tensor(1.0), "loss_other": torch.tensor(2.0)}, [])
    losses.set("denominator_prior", torch.tensor(1.0))
    with pytest.raises(KeyError, match="loss_other has no denominator_other"):
        normalised_terms(losses, DistInfo())


@pytest.mark.parametrize("rao_blackwell", [False, True])
def test_the_prior_loss_diagnoses_its_estimator_variance(rao_blackwell):
    """``diagnose=True`` adds the split-half variance of the step's own samples (the unweighted estimator, with
    the critic's baseline); without it the loss computes no diagnostic."""
    policy, td, env = policy_and_batch(b=8)
    config = EstimatorConfig(num_samples=8, baseline="critic", rao_blackwell_modes=rao_blackwell)
    critic = ValueOperator(torch.nn.Linear(6, 5), in_keys=[keys.HISTORY])
    prior = PriorPolicyGradientLoss(config, critic=critic, logit_weight=0.5)
    objective = PriorForecastObjective(prior=prior)

    def stratified(dist: TrajectoryMixture) -> tuple[torch.Tensor, torch.Tensor]:
        return dist.sample_stratified(8 // dist.num_modes), stratified_modes(8, dist.num_modes)[:, None].expand(8, 8)

    draw = stratified if rao_blackwell else mixture_samples(8)
    out, actors, stepped = step_losses(td, env, policy, objective, draw)
    assert "estimator_variance" not in out.keys()
    out = objective(actors, stepped, diagnose=True)
    dist = TrajectoryMixture(*(actors.get(k) for k in keys.MIXTURE_PARAMS))
    with torch.no_grad():
        value = critic(actors.copy()).get("state_value")
    expected = split_half_variance(
        dist,
        stepped.get(keys.ACTION),
        stepped.get(("next", keys.WAYPOINT_REWARD)),
        config,
        baseline_value=value,
        sample_modes=stepped.get(keys.SAMPLE_MODE),
    )
    assert torch.isfinite(expected) and expected > 0
    torch.testing.assert_close(out["estimator_variance"], expected, rtol=0, atol=0)


def test_the_loops_one_sampler_draws_every_losss_samples():
    """REINFORCE's samples are drawn as constants and stepped; the relaxation's are drawn with autograd on and
    not stepped (no reward read); each loss reads the draw it was given (here the loop's noise sampler)."""
    from rl_prior.objectives.relaxed import RelaxedPriorObjective
    from rl_prior.training.distributed import GlobalNoiseSampler

    policy, td, env = policy_and_batch(b=8)
    noise = GlobalNoiseSampler(seed=0)
    noise.set_batch(0, 8)
    seen = []

    def draw(dist: TrajectoryMixture) -> tuple[torch.Tensor, torch.Tensor]:
        seen.append(torch.is_grad_enabled())
        return noise.draw(dist, torch.arange(8), 4, stratified=False)

    relaxed = RelaxedPriorObjective(lambda y, _: y[..., 1].abs(), on="reparam", gamma=1.0)
    out, actors, stepped = step_losses(td, env, policy, PriorForecastObjective(extra=[relaxed]), draw)
    assert seen == [True] and ("next", keys.WAYPOINT_REWARD) not in stepped.keys(True)
    again, _ = noise.draw(TrajectoryMixture(*(actors.get(k) for k in keys.MIXTURE_PARAMS)), torch.arange(8), 4, False)
    torch.testing.assert_close(out["loss_relaxed"], again[..., 1].abs().sum(-1).mean(), rtol=0, atol=0)
    (grad,) = torch.autograd.grad(out["loss_relaxed"], actors.get(keys.LOC))
    assert grad.abs().sum() > 0  # through the samples to the means
    prior = PriorForecastObjective(prior=PriorPolicyGradientLoss(EstimatorConfig(num_samples=4)))
    _, _, stepped = step_losses(td, env, policy, prior, draw)
    assert seen == [True, False] and not stepped.get(keys.ACTION).requires_grad
    assert ("next", keys.WAYPOINT_REWARD) in stepped.keys(True)


def test_one_policy_forward_whatever_s():
    policy, td, env = policy_and_batch()
    calls = []
    policy.module.register_forward_hook(lambda *a: calls.append(1))
    for s in (4, 64):
        calls.clear()
        objective = PriorForecastObjective(MTPLoss(), PriorPolicyGradientLoss(EstimatorConfig(s)))
        step_losses(td, env, policy, objective, mixture_samples(s))
        assert len(calls) == 1


def test_prior_loss_reads_the_stepped_tensordict_through_its_keys():
    """The loss's value and gradient are the surrogate's on the env's samples and rewards; renamed keys work."""
    policy, td, env = policy_and_batch(b=8)
    actors = policy(env.reset(td))
    dist = TrajectoryMixture(*(actors.get(k) for k in keys.MIXTURE_PARAMS))
    samples = dist.sample((12,))
    stepped = env.step(broadcast_to_samples(actors, samples))  # a stride-0 [S, B] view
    assert stepped.get(keys.LOC).stride(0) == 0
    rewards = stepped.get(("next", keys.WAYPOINT_REWARD))
    assert torch.equal(rewards, HalfPlaneReward()(samples, td))
    config = EstimatorConfig(num_samples=12)
    loss = PriorPolicyGradientLoss(config, gamma=1.0)(stepped)["loss_prior"]
    expected = policy_gradient_surrogate(dist, samples, rewards, config)
    torch.testing.assert_close(loss, expected)
    renamed = stepped.rename_key_(("next", keys.WAYPOINT_REWARD), ("next", "my_reward"))
    other = PriorPolicyGradientLoss(config, gamma=1.0)
    other.set_keys(waypoint_reward=("next", "my_reward"))
    torch.testing.assert_close(other(renamed)["loss_prior"], expected)
    with pytest.raises(ValueError, match=r"reads a stepped \[S, B\] tensordict"):
        other(renamed[0])
    differing = renamed.clone()
    differing.get(keys.LOC)[1] += 1.0  # the samples of an actor no longer share one policy output
    with pytest.raises(ValueError, match="must share one policy output"):
        other(differing)


@pytest.mark.parametrize(
    "config",
    [EstimatorConfig(8, "trajectory"), EstimatorConfig(8, "waypoint"), EstimatorConfig(8, rao_blackwell_modes=True)],
    ids=lambda c: c.name,
)
def test_prior_loss_reads_the_mixture_per_actor_when_given(config):
    """Given the [B] tensordict the stepped one was broadcast from (as the loop's objective passes it), the loss
    reads the mixture there: the same value and gradient as through the [S, B] broadcast; other actors are refused."""
    policy, td, env = policy_and_batch(b=8)
    actors = policy(env.reset(td))
    dist = TrajectoryMixture(*(actors.get(k) for k in keys.MIXTURE_PARAMS))
    samples = dist.sample_stratified(2) if config.rao_blackwell_modes else dist.sample((8,))
    modes = stratified_modes(8, 4)[:, None].expand(8, 8)
    stepped = env.step(broadcast_to_samples(actors, samples).set(keys.SAMPLE_MODE, modes))
    loss = PriorPolicyGradientLoss(config, gamma=1.0)
    params = list(policy.parameters())
    through_broadcast = loss(stepped)["loss_prior"]
    per_actor = loss(stepped, actors)["loss_prior"]
    torch.testing.assert_close(per_actor, through_broadcast, rtol=0, atol=0)
    g_broadcast = torch.autograd.grad(through_broadcast, params, retain_graph=True)  # one policy forward
    g_per_actor = torch.autograd.grad(per_actor, params)
    for a, b in zip(g_per_actor, g_broadcast, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match=r"per_actor must be the \[B\] tensordict .* got \[4\]"):
        loss(stepped, actors[:4])


def test_objectives_know_no_environment_and_no_sampler():
    """The loss modules only read tensordicts: nothing in rl_prior/objectives steps an env or draws noise."""
    from pathlib import Path

    import rl_prior.objectives as objectives

    for path in Path(objectives.__file__).parent.glob("*.py"):
        text = path.read_text()
        for word in ("EnvBase", "import envs", "from envs", "sampler", "Sampler", "GlobalNoise"):
            assert word not in text, (path.name, word)
        if path.name == "variance.py":  # the gradient study draws its own replicates: a study, not a loss
            continue
        code = [line for line in text.splitlines() if not line.strip().startswith((">>>", "..."))]  # not doctests
        for call in ("rsample(", ".sample(", "sample_stratified(", "sample_from_noise(", "rand(", "randn("):
            assert not any(call in line for line in code), (path.name, call)


@pytest.mark.parametrize(
    "option",
    [
        EstimatorConfig(kind="trajectory", baseline="none"),
        EstimatorConfig(kind="waypoint", baseline="leave_one_out"),
        EstimatorConfig(kind="waypoint", baseline="leave_one_out", rao_blackwell_modes=True),
    ],
    ids=lambda o: o.name,
)
def test_split_half_variance_estimates_the_replicate_variance(option):
    """The logged ``estimator_variance`` (two halves of one batch's samples) against the trace of the covariance
    over independent replicates, w.r.t. the mixture parameters; within 15 % (R = 3000 replicates)."""
    toy = IndicatorToy(reward="halfplane", num_modes=2, num_waypoints=3, seed=0)
    r, s = 3000, 48
    base = toy.distribution(toy.params)
    params = [
        x.detach().expand(r, *x.shape).clone().requires_grad_(True) for x in (base.logits, base.loc, base.scale_tril)
    ]
    dist = TrajectoryMixture(*params, validate_args=False)
    modes = stratified_modes(s, 2) if option.rao_blackwell_modes else None

    def draw():
        return dist.sample_stratified(s // 2) if option.rao_blackwell_modes else dist.sample((s,))

    torch.manual_seed(0)
    samples = draw()
    estimate = split_half_variance(dist, samples, toy.waypoint_rewards(samples), option, sample_modes=modes) * r
    torch.manual_seed(1)
    samples = draw()
    surrogate = policy_gradient_surrogate(dist, samples, toy.waypoint_rewards(samples), option, sample_modes=modes)
    g = torch.autograd.grad(surrogate, params)
    per_actor = torch.cat([x.reshape(r, -1) for x in g], 1) * r
    replicate = per_actor.var(0).sum()
    assert abs(estimate / replicate - 1) < 0.15, (float(estimate), float(replicate))


def test_split_half_variance_is_nan_when_a_half_has_too_few_samples_per_mode():
    d = simple_dist()
    d = TrajectoryMixture(d.logits, d.loc.clone().requires_grad_(True), d.scale_tril)
    y, r = d.sample_stratified(2), torch.rand(4, 3, 4)  # S = 4, K = 2: one sample per mode in each half
    modes = stratified_modes(4, 2)
    loo = EstimatorConfig(baseline="leave_one_out", rao_blackwell_modes=True)
    assert torch.isnan(split_half_variance(d, y, r, loo, sample_modes=modes))
    plain = EstimatorConfig(baseline="none", rao_blackwell_modes=True)
    assert split_half_variance(d, y, r, plain, sample_modes=modes) >= 0


@pytest.mark.parametrize(("logit_w", "tril_w"), [(0.0, 1.0), (0.25, 1.0), (1.0, 0.0), (0.25, 0.5)])
def test_gradient_weights_scale_only_their_parameter(logit_w, tril_w):
    """``logit_weight``, ``scale_tril_weight``: same loss value; the gradient w.r.t. the logits (covariance
    factors) is exactly that weight times the paper's (both 1), the gradient w.r.t. the means unchanged."""
    policy, td, env = policy_and_batch(b=8)
    actors = policy(env.reset(td))
    params = [actors.get(k).detach().requires_grad_() for k in keys.MIXTURE_PARAMS]
    for key, p in zip(keys.MIXTURE_PARAMS, params, strict=True):
        actors.set(key, p)
    torch.manual_seed(1)
    samples = TrajectoryMixture(*params).sample((12,))
    stepped = env.step(broadcast_to_samples(actors, samples))
    grads = {}
    for w in ((1.0, 1.0), (logit_w, tril_w)):
        loss = PriorPolicyGradientLoss(EstimatorConfig(num_samples=12), gamma=1.0, logit_weight=w[0],
                                       scale_tril_weight=w[1])(stepped)  # fmt: skip
        grads[w] = (loss["loss_prior"].detach(), torch.autograd.grad(loss["loss_prior"], params))
    (value_1, (logits_1, loc_1, tril_1)), (value_w, (logits_g, loc_g, tril_g)) = grads[1.0, 1.0], grads[logit_w, tril_w]
    torch.testing.assert_close(value_w, value_1)
    assert logits_1.abs().max() > 0 and tril_1.abs().max() > 0
    torch.testing.assert_close(logits_g, logit_w * logits_1)
    torch.testing.assert_close(loc_g, loc_1)
    torch.testing.assert_close(tril_g, tril_w * tril_1)
    for name in ("logit_weight", "scale_tril_weight"):
        with pytest.raises(ValueError, match=f"{name} must be in"):
            PriorPolicyGradientLoss(EstimatorConfig(), **{name: 1.5})


def test_normalized_advantage_of_equal_rewards_is_zero_not_amplified_rounding():
    """Equal rewards of an actor (here 0.1 and 1.1, not exact in float32) carry no signal: the normalised
    leave-one-out advantages are zero, so the surrogate's gradient is exactly zero, not rounding noise / 1e-8."""
    d = simple_dist()
    logits = d.logits.detach().requires_grad_()
    dist = TrajectoryMixture(logits, d.loc, d.scale_tril)
    rewards = torch.tensor([0.1, 1.1, 0.1])[None, :, None].expand(64, 3, 4).contiguous()
    config = EstimatorConfig(baseline="leave_one_out", normalize_advantage=True)
    loss = policy_gradient_surrogate(dist, dist.sample((64,)), rewards, config)
    (grad,) = torch.autograd.grad(loss, logits)
    assert torch.equal(grad, torch.zeros_like(grad))


def test_the_step_builds_one_mixture_and_hands_it_to_every_loss(monkeypatch):
    """Issue 21 item 3: one ``TrajectoryMixture`` per step, sampled from and read by MTP and the prior."""
    import sys

    import rl_prior.distributions as distributions

    built = []
    real_init = distributions.TrajectoryMixture.__init__

    def counting(self, *args, **kwargs) -> None:
        if sys._getframe(1).f_code.co_name != "from_raw":  # not the policy head's (a parameter transform)
            built.append(self)
        real_init(self, *args, **kwargs)

    policy, td, env = policy_and_batch()
    objective = PriorForecastObjective(MTPLoss(beta=0.1), PriorPolicyGradientLoss(EstimatorConfig(num_samples=16)))
    sampled = []

    def draw(dist: TrajectoryMixture) -> tuple[torch.Tensor, torch.Tensor]:
        sampled.append(dist)
        return mixture_samples(16)(dist)

    monkeypatch.setattr(distributions.TrajectoryMixture, "__init__", counting)
    out, _, _ = step_losses(td, env, policy, objective, draw)
    assert len(built) == 1 and sampled == built
    assert {"loss_symmetric", "loss_prior"} <= set(out.keys())


def test_inner_checks_run_inside_the_step_only_with_the_debug_flag(monkeypatch):
    """Inside the training step's scope a NaN action reaches the env unchecked (the step's loss check catches
    its consequences); with ``RL_PRIOR_DEBUG_CHECKS=1`` the env refuses it, as it always does outside."""
    from envs import broadcast_to_samples
    from rl_prior.finite import DEBUG_CHECKS, inner_checks_skipped

    policy, td, env = policy_and_batch()
    actors = policy(env.reset(td))
    action = torch.zeros(2, *td.batch_size, 5, 2)
    action[0, 0, 1, 0] = float("nan")
    monkeypatch.delenv(DEBUG_CHECKS, raising=False)
    with pytest.raises(ValueError, match="non-finite waypoints"):
        env.step(broadcast_to_samples(actors, action))
    with inner_checks_skipped():
        env.step(broadcast_to_samples(actors, action))
        monkeypatch.setenv(DEBUG_CHECKS, "1")
        with pytest.raises(ValueError, match="non-finite waypoints"):
            env.step(broadcast_to_samples(actors, action))
