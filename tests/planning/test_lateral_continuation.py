"""The proposals' lateral move from the SDV's own slope and curvature (``ProposalConfig.continue_lateral``):
the quintic in closed form, the slope and curvature read off the reference line, and a lane change replanned
every 0.5 s that completes only when each plan goes on where the last left it."""

from __future__ import annotations

import math

import torch

from rl_prior.planning.proposals import ProposalConfig, lateral_profile, make_proposals
from rl_prior.planning.reference import (
    MAX_LATERAL_SLOPE,
    REFERENCE_STEP_M,
    lateral_state,
    project,
    resample,
)

F64 = torch.float64


def straight_line(y: float = 0.0) -> torch.Tensor:
    """A line along +x at height ``y``, from -60 to 200 m, every ``REFERENCE_STEP_M`` (its first 30 m are
    ``reference_line``'s straight extension behind the first lane: ``lateral_state``'s ``start_s``)."""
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


def test_the_slope_and_curvature_are_read_off_the_line() -> None:
    """Positions 1 m apart on ``y = 0.1 x + 0.025 x^2`` beside a line along +x: backward differences are exact
    on a parabola, so the slope now is 0.1 and the curvature 0.05; fewer or standing positions give none."""
    line = straight_line(y=1.0)
    x = torch.tensor([-2.0, -1.0, 0.0], dtype=F64)
    positions = torch.stack([x, 0.1 * x + 0.025 * x**2], -1)
    slope, curvature = lateral_state(line, positions)
    assert abs(slope - 0.1) < 1e-9 and abs(curvature - 0.05) < 1e-9
    slope, curvature = lateral_state(line, positions[1:])  # two: the last interval's slope, no curvature
    assert abs(slope - 0.075) < 1e-9 and curvature == 0.0
    assert lateral_state(line, positions[-1:]) == (0.0, 0.0)
    assert lateral_state(line, positions[[2, 2, 2]]) == (0.0, 0.0)  # standing
    steep = torch.stack([x, 0.6 * x], -1)
    assert lateral_state(line, steep) == (MAX_LATERAL_SLOPE, 0.0)
    # the line's first lane starting 1.5 m behind the SDV (x = -1.5): the position before it is not on it
    slope, curvature = lateral_state(line, positions, start_s=58.5)
    assert abs(slope - 0.075) < 1e-9 and curvature == 0.0
    assert lateral_state(line, positions, start_s=60.5) == (0.0, 0.0)


def test_a_path_along_a_bent_line_has_no_slope_however_its_heading_turns() -> None:
    """A junction's lane bends in 20-30 degree corners; positions on it, either side of a corner, are on the
    line (``d = 0``): no slope and no curvature, where a heading would differ from the line's by the corner."""
    bend = math.radians(27.0)
    pts = torch.tensor([[-40.0, 0.0], [0.0, 0.0], [60.0 * math.cos(bend), 60.0 * math.sin(bend)]], dtype=F64)
    line = torch.from_numpy(resample(pts.numpy(), REFERENCE_STEP_M))  # its first lane: 40 m before the bend
    on = torch.tensor([[-1.0, 0.0], [0.0, 0.0], [math.cos(bend), math.sin(bend)]], dtype=F64)
    slope, curvature = lateral_state(line, on)
    assert abs(slope) < 1e-9 and abs(curvature) < 1e-9


def replanned_lane_change(continue_lateral: bool, v: float = 8.0, steps: int = 8) -> list[float]:
    """The SDV one lane (3.5 m) right of a straight line at ``v``, replanned every 0.5 s: each plan is the
    proposal holding ``v`` onto the line, driven for 0.5 s; the offsets after each step."""
    config = ProposalConfig(continue_lateral=continue_lateral)
    line, times = straight_line(), torch.arange(6, dtype=F64) * 0.1
    pose, past, out = torch.tensor([0.0, -3.5, 0.0], dtype=F64), torch.tensor([[0.0, -3.5]], dtype=F64), []
    for _ in range(steps):
        c, s = math.cos(pose[2]), math.sin(pose[2])
        rot = torch.tensor([[c, -s], [s, c]], dtype=F64)  # the SDV's frame: rotated and shifted by its pose
        local = (line - pose[:2]) @ rot
        s0, d0 = project(local, torch.zeros(2, dtype=F64))
        lateral0 = lateral_state(local, (past - pose[:2]) @ rot)
        p = make_proposals(local, float(s0), float(d0), v, 0.0, times, config, lateral0)
        k = int(((p.target_speed - v).abs() * 100 + p.target_offset.abs()).argmin())
        xy = p.xy[k] @ rot.T + pose[:2]  # back to the world
        past = xy[-3:]
        pose = torch.tensor([*xy[-1], p.heading[k, -1] + pose[2]], dtype=F64)
        out.append(float(pose[1]))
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
