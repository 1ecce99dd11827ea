"""TrajectoryMixture against torch references, its samplers' moments, the smooth sampler, and bad input."""

from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import Categorical, Independent, MixtureSameFamily, MultivariateNormal

from rl_prior.distributions import TrajectoryMixture, bivariate_normal_log_prob, scale_tril_from_sigma_rho


def random_mixture(batch=(4,), k=3, t=5, dtype=torch.float64, seed=0) -> TrajectoryMixture:
    g = torch.Generator().manual_seed(seed)
    raw = torch.randn(*batch, k, t, 5, generator=g, dtype=dtype)
    scores = torch.randn(*batch, k, generator=g, dtype=dtype)
    return TrajectoryMixture.from_raw(scores, raw)


def reference(d: TrajectoryMixture) -> MixtureSameFamily:
    comp = Independent(MultivariateNormal(d.loc, scale_tril=d.scale_tril), 1)
    return MixtureSameFamily(Categorical(logits=d.logits), comp)


def test_log_prob_matches_torch_mixture_float64():
    d = random_mixture(batch=(2, 3))
    ref = reference(d)
    y = ref.sample((7,))
    assert (d.log_prob(y) - ref.log_prob(y)).abs().max() < 1e-10
    # component and waypoint marginals against MultivariateNormal directly
    mvn = MultivariateNormal(d.loc, scale_tril=d.scale_tril)
    comp_ref = mvn.log_prob(y.unsqueeze(-3))  # [7, 2, 3, K, T]
    assert (d.waypoint_component_log_prob(y) - comp_ref).abs().max() < 1e-10
    assert (d.component_log_prob(y) - comp_ref.sum(-1)).abs().max() < 1e-10
    wp_ref = torch.logsumexp(torch.log_softmax(d.logits, -1)[..., None] + comp_ref, dim=-2)
    assert (d.waypoint_log_prob(y) - wp_ref).abs().max() < 1e-10
    assert (d.mean - ref.mean).abs().max() < 1e-12


def test_log_prob_is_stable_far_from_every_mode():
    d = random_mixture()
    y = torch.full((4, 5, 2), 1e3, dtype=torch.float64)
    lp = d.log_prob(y)
    assert torch.isfinite(lp).all() and (lp < -1e4).all()
    assert torch.isfinite(d.waypoint_log_prob(y)).all()


def test_bivariate_log_prob_closed_form():
    # N(0 | 0, diag(4, 9)) = 1 / (2 pi * 2 * 3)
    val = bivariate_normal_log_prob(torch.zeros(2), torch.zeros(2), torch.diag(torch.tensor([2.0, 3.0])))
    assert math.isclose(val.item(), -math.log(2 * math.pi * 6), rel_tol=1e-6)


def test_from_raw_parametrisation_is_safe():
    raw = torch.tensor([[[[0.0, 0.0, -50.0, 80.0, 100.0]]]])  # extreme raw sigma and rho
    d = TrajectoryMixture.from_raw(torch.zeros(1, 1), raw, sigma_min=0.1, rho_max=0.9)
    cov = d.covariance_matrix[0, 0, 0]
    sx, sy = cov[0, 0].sqrt(), cov[1, 1].sqrt()
    rho = cov[0, 1] / (sx * sy)
    assert sx >= 0.1 - 1e-6 and torch.isfinite(sy) and sy > 79
    assert abs(rho.item()) <= 0.9 + 1e-6
    l = scale_tril_from_sigma_rho(torch.tensor(2.0), torch.tensor(3.0), torch.tensor(0.5))
    expected = torch.tensor([[4.0, 3.0], [3.0, 9.0]])
    assert torch.allclose(l @ l.T, expected, atol=1e-6)


@pytest.mark.parametrize("method", ["sample", "rsample"])
def test_sample_moments_match_parameters(method):
    torch.manual_seed(0)
    d = random_mixture(batch=(2,), k=3, t=4)
    n = 200_000
    y = getattr(d, method)((n,))
    assert y.shape == (n, 2, 4, 2)
    ref = reference(d)
    # mean: 5 standard errors of the per-coordinate sample mean
    se = ref.variance.sqrt() / math.sqrt(n)
    assert ((y.mean(0) - ref.mean).abs() < 5 * se).all()
    # the mode frequencies and per-mode covariance: assign samples to modes by the sampler's own draw
    torch.manual_seed(1)
    u, _ = d.draw_noise((n,))
    modes = d.modes_from_uniform(u)
    freq = torch.stack([(modes == k).double().mean(0) for k in range(3)], -1)
    assert (freq - d.mode_probs).abs().max() < 5 * math.sqrt(0.25 / n)
    # the full mixture covariance of waypoint 0 matches the closed form
    cov_ref = ref.variance[:, 0]  # [2, 2] diagonal variances
    assert ((y[:, :, 0].var(0) - cov_ref).abs() / cov_ref < 0.03).all()


def test_rsample_is_reparameterised_and_sample_is_not():
    d0 = random_mixture()
    loc = d0.loc.clone().requires_grad_(True)
    d = TrajectoryMixture(d0.logits, loc, d0.scale_tril)
    d.rsample((3,)).sum().backward()
    assert loc.grad is not None and loc.grad.abs().sum() > 0
    assert not d.sample((3,)).requires_grad


def test_smooth_sampler_keeps_whitened_offset_constant_over_time():
    torch.manual_seed(0)
    d = TrajectoryMixture(torch.zeros(2, 1), torch.randn(2, 1, 6, 2), random_mixture((2,), 1, 6).scale_tril.float())
    y = d.sample_smooth((10,))  # [10, 2, 6, 2]
    eps = torch.linalg.solve_triangular(d.scale_tril[:, 0], (y - d.loc[:, 0]).unsqueeze(-1), upper=False).squeeze(-1)
    assert (eps - eps[..., :1, :]).abs().max() < 1e-4
    # and it is not constant across samples
    assert eps[:, 0, 0].std(0).min() > 0.1
    # independent sampler: not constant over time
    y2 = d.sample((10,))
    eps2 = torch.linalg.solve_triangular(d.scale_tril[:, 0], (y2 - d.loc[:, 0]).unsqueeze(-1), upper=False)
    assert (eps2.squeeze(-1) - eps2.squeeze(-1)[..., :1, :]).abs().max() > 0.1


def test_stratified_samples_layout():
    torch.manual_seed(0)
    loc = torch.stack([torch.full((3, 2), -100.0), torch.full((3, 2), 100.0)])  # two far-apart modes
    d = TrajectoryMixture(torch.tensor([5.0, -5.0]), loc, 0.1 * torch.eye(2).expand(2, 3, 2, 2))
    y = d.sample_stratified(4)  # [8, 3, 2], sample s from mode s % 2
    assert y.shape == (8, 3, 2)
    assert (y[0::2] < -90).all() and (y[1::2] > 90).all()


def test_gradients_finite_on_extreme_values():
    raw = (torch.randn(3, 16, 11, 5) * 30).requires_grad_(True)
    scores = (torch.randn(3, 16) * 30).requires_grad_(True)
    d = TrajectoryMixture.from_raw(scores, raw)
    y = torch.randn(3, 11, 2) * 50
    (d.log_prob(y).sum() + d.waypoint_log_prob(y).sum()).backward()
    assert torch.isfinite(raw.grad).all() and torch.isfinite(scores.grad).all()


def test_bad_input_raises_clear_errors():
    eye = torch.eye(2).expand(4, 3, 5, 2, 2)
    with pytest.raises(ValueError, match="loc must be"):
        TrajectoryMixture(torch.zeros(4, 2), torch.zeros(4, 3, 5, 2), eye)  # K mismatch
    with pytest.raises(ValueError, match="scale_tril must be"):
        TrajectoryMixture(torch.zeros(4, 3), torch.zeros(4, 3, 5, 2), torch.eye(2).expand(4, 3, 6, 2, 2))  # T
    with pytest.raises(ValueError, match="non-finite"):
        TrajectoryMixture(torch.tensor([[0.0, float("nan"), 0.0]]), torch.zeros(1, 3, 5, 2), eye[:1])
    with pytest.raises(ValueError, match="positive diagonal"):
        TrajectoryMixture(torch.zeros(1, 3), torch.zeros(1, 3, 5, 2), torch.zeros(1, 3, 5, 2, 2))
    d = TrajectoryMixture(torch.zeros(4, 3), torch.zeros(4, 3, 5, 2), eye)
    with pytest.raises(ValueError, match="value must be"):
        d.log_prob(torch.zeros(4, 6, 2))
    with pytest.raises(ValueError, match="5"):
        TrajectoryMixture.from_raw(torch.zeros(4, 3), torch.zeros(4, 3, 5, 4))


@pytest.mark.parametrize("method", ["log_prob", "waypoint_log_prob"])
@pytest.mark.parametrize("sample_shape", [(), (5,), (3, 2)])
def test_fused_log_prob_gradients_match_autograd(method, sample_shape):
    """The hand-written backward (constant y) against plain autograd (y marked differentiable), float64."""
    g = torch.Generator().manual_seed(0)
    raw = torch.randn(4, 3, 6, 5, generator=g, dtype=torch.float64, requires_grad=True)
    scores = torch.randn(4, 3, generator=g, dtype=torch.float64, requires_grad=True)
    y = TrajectoryMixture.from_raw(scores, raw).sample(sample_shape)
    weights = torch.randn(getattr(TrajectoryMixture.from_raw(scores, raw), method)(y).shape, dtype=torch.float64)

    def grads(value):
        out = getattr(TrajectoryMixture.from_raw(scores, raw), method)(value)
        return out, torch.autograd.grad((out * weights).sum(), [raw, scores])

    fused_out, fused = grads(y)
    ref_out, ref = grads(y.clone().requires_grad_(True))
    assert (fused_out - ref_out).abs().max() < 1e-10
    for a, b in zip(fused, ref, strict=True):
        assert (a - b).abs().max() < 1e-10


def test_fused_log_prob_broadcasts_parameters():
    """Mixture parameters shared across a batch (size-1 dims) get their gradient summed back."""
    loc = torch.randn(1, 3, 4, 2, dtype=torch.float64, requires_grad=True)
    tril = (torch.eye(2, dtype=torch.float64) * 0.7).expand(1, 3, 4, 2, 2).clone().requires_grad_(True)
    logits = torch.zeros(5, 3, dtype=torch.float64, requires_grad=True)
    y = torch.randn(7, 5, 4, 2, dtype=torch.float64)
    d = TrajectoryMixture(logits, loc, tril)
    g_fused = torch.autograd.grad(d.waypoint_log_prob(y).sum(), [loc, tril, logits])
    g_ref = torch.autograd.grad(d.waypoint_log_prob(y.clone().requires_grad_(True)).sum(), [loc, tril, logits])
    for a, b in zip(g_fused, g_ref, strict=True):
        assert a.shape == b.shape and (a - b).abs().max() < 1e-10


# --- API errors that name the problem (issue rows 5, 18) ---------------------------------------------------


def test_non_lower_triangular_scale_tril_is_rejected():
    """Row 5: ``[[1, 2], [2, 1]]`` was accepted, ``log_prob`` ignoring the 2 that ``covariance_matrix`` used."""
    tril = torch.tensor([[1.0, 2.0], [2.0, 1.0]]).expand(1, 1, 1, 2, 2)
    with pytest.raises(ValueError, match=r"scale_tril must be lower-triangular; 1 matrices have a nonzero upper"):
        TrajectoryMixture(torch.zeros(1, 1), torch.zeros(1, 1, 1, 2), tril)
    ok = TrajectoryMixture(torch.zeros(1, 1), torch.zeros(1, 1, 1, 2), torch.tril(tril))
    torch.testing.assert_close(ok.covariance_matrix, torch.tril(tril) @ torch.tril(tril).mT)


def test_mismatched_batch_shapes_name_the_shapes():
    """Row 18 (mixture part): a raw broadcast error before."""
    with pytest.raises(ValueError, match=r"batch shapes do not broadcast: logits \[3\] .* loc \[4\]"):
        TrajectoryMixture(torch.zeros(3, 2), torch.zeros(4, 2, 5, 2), torch.eye(2).expand(4, 2, 5, 2, 2))
    d = TrajectoryMixture(torch.zeros(3, 2), torch.zeros(3, 2, 5, 2), torch.eye(2).expand(3, 2, 5, 2, 2))
    with pytest.raises(ValueError, match=r"batch dims \[7, 4\] that do not broadcast with the batch shape \[3\]"):
        d.log_prob(torch.zeros(7, 4, 5, 2))
    assert d.log_prob(torch.zeros(7, 3, 5, 2)).shape == (7, 3)


def test_parameters_checked_at_the_boundary_and_inside_a_step_only_when_debugging(monkeypatch):
    """Every mixture built outside a training step checks its parameters (no cache of what passed); inside
    ``inner_checks_skipped`` (the loop's step, whose losses are checked instead) only with
    ``RL_PRIOR_DEBUG_CHECKS=1``; ``validate_args`` True or False decides either way."""
    import rl_prior.distributions as distributions
    from rl_prior.finite import DEBUG_CHECKS, inner_checks_skipped

    calls = []
    real = distributions.all_finite
    monkeypatch.setattr(distributions, "all_finite", lambda x: calls.append(1) or real(x))
    monkeypatch.delenv(DEBUG_CHECKS, raising=False)
    logits, loc = torch.zeros(2, 3), torch.zeros(2, 3, 5, 2)
    tril = torch.eye(2).expand(2, 3, 5, 2, 2).clone()
    TrajectoryMixture(logits, loc, tril)
    TrajectoryMixture(logits, loc, tril)
    assert len(calls) == 6  # logits, loc, scale_tril, each time
    bad = loc.clone()
    bad[1, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="loc has non-finite"):
        TrajectoryMixture(logits, bad, tril)
    calls.clear()
    with inner_checks_skipped():
        TrajectoryMixture(logits, bad, tril)  # not checked: the step's loss check catches what this would
        assert not calls
        with pytest.raises(ValueError, match="loc has non-finite"):
            TrajectoryMixture(logits, bad, tril, validate_args=True)
        monkeypatch.setenv(DEBUG_CHECKS, "1")
        with pytest.raises(ValueError, match="loc has non-finite"):
            TrajectoryMixture(logits, bad, tril)
        monkeypatch.setenv(DEBUG_CHECKS, "0")
        TrajectoryMixture(logits, bad, tril)
    monkeypatch.delenv(DEBUG_CHECKS)
    calls.clear()
    TrajectoryMixture(logits, bad, tril, validate_args=False)
    assert not calls
    tril[0, 0, 0, 1, 1] = -1.0
    with pytest.raises(ValueError, match="positive diagonal"):
        TrajectoryMixture(logits, loc, tril)
