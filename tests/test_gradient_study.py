"""``gradient_study`` (variance, bias and cost of each option against S) on the indicator toy, whose gradient
w.r.t. the mixture parameters is known in closed form (``IndicatorToy.exact_mixture_gradient``).

Fixed seeds, R = 200 repeats per (option, S). Tolerances:
- without a baseline the S samples are independent, so the variance is exactly ``1/S`` times one sample's: the
  ratio over a 4x step in S must be 4 within 20 % (about 4 standard errors of the ratio at R = 200);
- unbiased options: the bias (along the exact gradient) within 4 of its standard errors;
- the plain mean baseline shrinks the gradient by ``(S-1)/S``: its measured relative bias within 4 standard
  errors of ``-1/S``, and at S = 4 (``-0.25``) more than 4 standard errors below 0.
"""

from __future__ import annotations

import pytest
import torch

from rl_prior.objectives import EstimatorConfig
from rl_prior.studies.estimator_toy import IndicatorToy
from rl_prior.studies.gradient import (
    ReferenceGradient,
    expected_waypoint_rewards,
    gradient_study,
    reference_gradient,
    supports,
)

TOY = IndicatorToy(reward="halfplane", num_modes=4, num_waypoints=5, seed=0)
SIZES = [4, 16, 64]
OPTIONS = [
    EstimatorConfig(kind="trajectory", baseline="none"),
    EstimatorConfig(kind="waypoint", baseline="none"),
    EstimatorConfig(kind="waypoint", baseline="mean"),
    EstimatorConfig(kind="waypoint", baseline="leave_one_out"),
    EstimatorConfig(kind="waypoint", baseline="critic"),
    EstimatorConfig(kind="waypoint", baseline="leave_one_out", rao_blackwell_modes=True),
]


def exact_reference() -> ReferenceGradient:
    with torch.no_grad():
        expected = TOY.expected_waypoint_rewards(TOY.params)
    return ReferenceGradient(
        mean=TOY.exact_mixture_gradient(), variance_trace=0.0, along_variance=0.0, waypoint_reward_mean=expected
    )


@pytest.fixture(scope="module")
def rows():
    torch.set_num_threads(1)
    study = gradient_study(TOY.distribution(TOY.params), TOY.waypoint_rewards, OPTIONS, SIZES, exact_reference(), 200)
    return {(r.option.name, r.num_samples): r for r in study}


def test_variance_of_independent_samples_shrinks_as_one_over_s(rows):
    for name in ("trajectory/none", "waypoint/none"):
        for small, large in zip(SIZES, SIZES[1:], strict=False):
            ratio = rows[name, small].variance / rows[name, large].variance
            assert abs(ratio / (large / small) - 1) < 0.2, (name, small, large, ratio)


def test_unbiased_options_show_no_bias_and_the_mean_baseline_shows_minus_one_over_s(rows):
    for (name, s), r in rows.items():
        if r.option.unbiased:
            assert abs(r.bias_z) < 4, (name, s, r.bias, r.bias_se)
        else:
            assert abs(r.bias + 1 / s) < 4 * r.bias_se, (name, s, r.bias, r.bias_se)
    assert rows["waypoint/mean", 4].bias_z < -4


def test_baselines_lower_the_variance_and_the_study_leaves_out_what_an_option_cannot_do(rows):
    for s in SIZES:
        assert rows["waypoint/leave_one_out", s].variance < rows["waypoint/none", s].variance / 2
        assert rows["waypoint/critic", s].variance < rows["waypoint/none", s].variance / 2
        assert rows["waypoint/none", s].variance < rows["trajectory/none", s].variance
    # K = 4: Rao-Blackwell's leave-one-out needs 2 samples per mode, so S = 8 at least
    assert ("waypoint/leave_one_out/rao_blackwell", 4) not in rows
    assert ("waypoint/leave_one_out/rao_blackwell", 16) in rows
    assert all(r.seconds > 0 and r.cost > 0 and r.repeats == 200 for r in rows.values())
    rb = EstimatorConfig(baseline="leave_one_out", rao_blackwell_modes=True)
    assert not supports(rb, 4, 4) and not supports(rb, 12, 8) and supports(rb, 16, 8)


def test_the_sampled_reference_matches_the_exact_gradient_within_its_noise():
    dist = TOY.distribution(TOY.params)
    option = EstimatorConfig(kind="waypoint", baseline="leave_one_out", rao_blackwell_modes=True)
    ref = reference_gradient(dist, TOY.waypoint_rewards, option, num_samples=2048, chunks=8, seed=3)
    exact = exact_reference()
    # E|ref - exact|^2 = tr Cov(ref): over ~100 coordinates the squared error stays near it
    assert (ref.mean - exact.mean).square().sum() < 3 * ref.variance_trace
    # the oracle critic: stratified samples, each mode weighted by its probability (16384 samples: SE < 0.004)
    assert (ref.waypoint_reward_mean - exact.waypoint_reward_mean).abs().max() < 0.02


def test_expected_waypoint_rewards_weights_stratified_modes_by_their_probability():
    dist = TOY.distribution(TOY.params)
    rewards = torch.arange(4.0).repeat(3)[:, None].expand(12, 5)  # stratified: sample s from mode s % 4 earns s % 4
    expected = (dist.mode_probs * torch.arange(4.0)).sum()
    torch.testing.assert_close(expected_waypoint_rewards(dist, rewards, stratified=True), expected.expand(5))
    torch.testing.assert_close(expected_waypoint_rewards(dist, rewards, stratified=False), torch.full((5,), 1.5))


def test_bad_reference_options_fail_clearly():
    dist = TOY.distribution(TOY.params)
    with pytest.raises(ValueError, match="unbiased"):
        reference_gradient(dist, TOY.waypoint_rewards, EstimatorConfig(baseline="mean"))
    with pytest.raises(ValueError, match="chunks"):
        reference_gradient(dist, TOY.waypoint_rewards, EstimatorConfig(), chunks=1)
    with pytest.raises(ValueError, match="not over this distribution"):
        gradient_study(
            dist, TOY.waypoint_rewards, OPTIONS, [4], ReferenceGradient(torch.zeros(3), 0, 0, torch.zeros(5))
        )
