"""The proposals' lateral move from a slope and curvature (``ProposalConfig.continue_lateral``): the quintic
and its derivatives in closed form, and a lane change replanned every 0.5 s that completes only when each
plan goes on where the last left it."""

from __future__ import annotations

import torch

from rl_prior.planning.proposals import (
    ProposalConfig,
    lateral_derivatives,
    lateral_length,
    lateral_profile,
    make_proposals,
)
from rl_prior.planning.reference import (
    REFERENCE_STEP_M,
)

F64 = torch.float64


def straight_line(y: float = 0.0) -> torch.Tensor:
    """A line along +x at height ``y``, from -60 to 200 m, every ``REFERENCE_STEP_M``."""
    x = torch.arange(-60.0, 200.0, REFERENCE_STEP_M, dtype=F64)
    return torch.stack([x, torch.full_like(x, y)], -1)


def test_the_quintic_starts_on_the_slope_and_curvature_and_ends_level_on_the_target() -> None:
    L, d0, slope0, curv0, target = 24.0, -3.5, 0.12, 0.004, torch.tensor([0.0, 1.0], dtype=F64)
    h = 1e-3
    s = torch.tensor([[0.0, h, 2 * h, L - 2 * h, L - h, L, L + 5.0]], dtype=F64)
    d = lateral_profile(d0, target, s, L, slope0, curv0)[0]  # [D, 7]
    assert torch.all(d[:, 0] == d0)
    torch.testing.assert_close((d[:, 1] - d[:, 0]) / h, torch.full((2,), slope0, dtype=F64), atol=1e-4, rtol=0)
    curvature = (d[:, 2] - 2 * d[:, 1] + d[:, 0]) / h**2
    torch.testing.assert_close(curvature, torch.full((2,), curv0, dtype=F64), atol=1e-4, rtol=0)
    torch.testing.assert_close(d[:, 5], target, atol=1e-12, rtol=0)
    torch.testing.assert_close(d[:, 6], target, atol=1e-12, rtol=0)  # held past the move's end
    assert float((d[:, 5] - d[:, 4]).abs().max()) < 1e-9  # level at the end (slope ~ h^2 there)


def test_from_rest_the_move_is_the_smoothstep_bit_for_bit() -> None:
    s = torch.linspace(0.0, 40.0, 41, dtype=F64)[None]
    target = torch.linspace(-3.5, 3.5, 15, dtype=F64)
    u = (s / 30.0).clamp(max=1.0)[:, None, :]
    smoothstep = 0.4 + (target[None, :, None] - 0.4) * (u**3 * (10.0 - 15.0 * u + 6.0 * u**2))
    assert torch.equal(lateral_profile(0.4, target, s, 30.0), smoothstep)
    assert torch.equal(lateral_profile(0.4, target, s, 30.0, 0.0, 0.0), smoothstep)


def test_the_derivatives_are_the_profiles_own() -> None:
    """``lateral_derivatives`` against central differences of ``lateral_profile`` along a move from a slope
    and curvature, and 0 once the move is done."""
    L, d0, slope0, curv0, h = 24.0, -3.5, 0.12, 0.004, 1e-4
    target = torch.tensor([0.0, 1.0, -2.0], dtype=F64)
    for at in (0.0, 3.0, 11.0, 20.0, 30.0):
        s = torch.tensor([[at - h, at, at + h]], dtype=F64)
        d = lateral_profile(d0, target, s, L, slope0, curv0)[0]  # [3 targets, 3]
        slope, curvature = lateral_derivatives(d0, target, torch.full((3,), at, dtype=F64), L, slope0, curv0)
        if at == 0.0:
            torch.testing.assert_close(slope, torch.full((3,), slope0, dtype=F64))
            torch.testing.assert_close(curvature, torch.full((3,), curv0, dtype=F64))
            continue
        torch.testing.assert_close(slope, (d[:, 2] - d[:, 0]) / (2 * h), atol=1e-6, rtol=0)
        torch.testing.assert_close(curvature, (d[:, 2] - 2 * d[:, 1] + d[:, 0]) / h**2, atol=1e-4, rtol=0)
        if at >= L:
            assert torch.all(slope == 0.0) and torch.all(curvature == 0.0)


def replanned_lane_change(continue_lateral: bool, v: float = 8.0, steps: int = 8) -> list[float]:
    """The SDV one lane (3.5 m) right of a straight line at ``v``, replanned every 0.5 s: each plan is the
    proposal holding ``v`` onto the line, driven for 0.5 s, its lateral move going on from the last plan's
    slope and curvature where the SDV then is (``lateral_derivatives``; ``closed_loop.LateralCarry``) or from
    rest; the offsets after each step."""
    config = ProposalConfig(continue_lateral=continue_lateral)
    line, times = straight_line(), torch.arange(6, dtype=F64) * 0.1
    d, lateral0, out = -3.5, (0.0, 0.0), []
    for _ in range(steps):
        p = make_proposals(line, 60.0, d, v, 0.0, times, config, lateral0)
        k = int(((p.target_speed - v).abs() * 100 + p.target_offset.abs()).argmin())
        slope, curvature = lateral_derivatives(
            d,
            p.target_offset[k : k + 1],
            p.s[k, -1:] - 60.0,
            lateral_length(v, config),
            *(lateral0 if continue_lateral else (0.0, 0.0)),
        )
        d, lateral0 = float(p.d[k, -1]), (float(slope[0]), float(curvature[0]))
        out.append(d)
    return out


def test_a_replanned_lane_change_completes_only_when_it_goes_on_from_its_slope() -> None:
    """From rest every 0.5 s, each plan covers ``q(1/6)`` = 3.5 % of what is left (at 8 m/s the move takes
    24 m; 4 m a step): after 4 s the SDV is still over 2 m off the line. Going on from its slope and
    curvature it is on the line (within 0.3 m) after 4 s, overshoots by less than 0.3 m and settles."""
    rest = replanned_lane_change(False)
    goes_on = replanned_lane_change(True, steps=16)
    assert abs(rest[-1]) > 2.0
    assert abs(goes_on[7]) < 0.3 and max(goes_on) < 0.3 and abs(goes_on[-1]) < 0.05
    assert all(b >= a - 1e-9 for a, b in zip(rest, rest[1:], strict=False))  # from rest: monotone, slow
