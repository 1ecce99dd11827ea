"""MTPLoss against hand-computed values, validity masks, and bad input."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from rl_prior import keys
from rl_prior.objectives import MTPLoss, closest_mode


def two_mode_batch(future, valid) -> TensorDict:
    loc = torch.tensor([[[0.0, 0.0], [1.0, 0.0]], [[0.5, 0.0], [0.0, 5.0]]])  # [K=2, T=2, 2]
    tril = torch.diag(torch.tensor([1.0, 2.0])).expand(2, 2, 2, 2)
    return TensorDict(
        {
            keys.LOGITS: torch.tensor([[0.0, math.log(3.0)]]),  # p(a^0) = 1/4
            keys.LOC: loc[None],
            keys.SCALE_TRIL: tril[None],
            keys.FUTURE: torch.tensor([future]),
            keys.FUTURE_VALID: torch.tensor([valid]),
        },
        [1],
    )


def gaussian_nll(dx: float, dy: float) -> float:
    # -log N((dx, dy) | 0, diag(1, 4))
    return 0.5 * (dx**2 + dy**2 / 4.0) + math.log(2 * math.pi) + math.log(2.0)


def test_closest_mode_uses_mean_distance_over_valid_waypoints():
    td = two_mode_batch([[0.1, 0.0], [0.0, 5.0]], [True, True])
    assert closest_mode(td[keys.LOC], td[keys.FUTURE], td[keys.FUTURE_VALID]).item() == 1
    td = two_mode_batch([[0.1, 0.0], [0.0, 5.0]], [True, False])
    assert closest_mode(td[keys.LOC], td[keys.FUTURE], td[keys.FUTURE_VALID]).item() == 0


def test_mtp_loss_hand_computed_both_valid():
    out = MTPLoss(beta=1.0)(two_mode_batch([[0.1, 0.0], [0.0, 5.0]], [True, True]))
    # k_hat = 1 (p = 3/4): offsets (-0.4, 0) and (0, 0)
    nll = gaussian_nll(-0.4, 0.0) + gaussian_nll(0.0, 0.0)
    ce = -math.log(0.75)
    assert math.isclose(out["symmetric_nll"].item(), nll, rel_tol=1e-6)
    assert math.isclose(out["symmetric_mode_ce"].item(), ce, rel_tol=1e-6)
    assert math.isclose(out["loss_symmetric"].item(), nll + ce, rel_tol=1e-6)


def test_mtp_loss_ignores_invalid_waypoints_even_if_nan():
    out = MTPLoss(beta=0.1)(two_mode_batch([[0.1, 0.0], [float("nan"), float("nan")]], [True, False]))
    nll = gaussian_nll(0.1, 0.0)  # k_hat = 0, only t = 0
    ce = -math.log(0.25)
    assert math.isclose(out["loss_symmetric"].item(), 0.1 * (nll + ce), rel_tol=1e-6)


def test_actor_without_valid_future_is_not_supervised_and_grads_finite():
    td = two_mode_batch([[0.1, 0.0], [0.0, 5.0]], [True, True])
    td = torch.cat([td, two_mode_batch([[float("nan")] * 2] * 2, [False, False])])
    td[keys.LOC] = td[keys.LOC].clone().requires_grad_(True)
    out = MTPLoss(beta=1.0)(td)
    assert out["num_supervised"].item() == 1
    out["loss_symmetric"].backward()
    grad = td[keys.LOC].grad
    assert torch.isfinite(grad).all() and grad[1].abs().sum() == 0


def test_mtp_loss_bad_input():
    td = two_mode_batch([[0.1, float("inf")], [0.0, 5.0]], [True, True])
    with pytest.raises(ValueError, match="non-finite"):
        MTPLoss()(td)
    td = two_mode_batch([[0.1, 0.0], [0.0, 5.0]], [True, True])
    td[keys.FUTURE] = torch.zeros(1, 3, 2)  # T = 3 against a T = 2 mixture
    td[keys.FUTURE_VALID] = torch.ones(1, 3, dtype=torch.bool)
    with pytest.raises(ValueError, match="does not match"):
        MTPLoss()(td)
