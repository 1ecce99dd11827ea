"""The kinematic definitions shared by the planner's costs and the open-loop metrics, on closed forms."""

from __future__ import annotations

import math

import pytest
import torch

from rl_prior.planning.kinematics import headings_along, jerk, lateral_acceleration
from rl_prior.planning.proposals import lateral_profile, speed_profile_arc
from rl_prior.planning.reference import REFERENCE_STEP_M, frenet_to_xy, project, resample


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_lateral_acceleration_on_a_circle(direction: float) -> None:
    v, radius, dt = 10.0, 50.0, 0.5
    t = torch.arange(11, dtype=torch.float64) * dt
    angle = v * t / radius  # a left turn (counter-clockwise) for direction +1, a right turn for -1
    xy = radius * torch.stack([torch.sin(angle), direction * (1 - torch.cos(angle))], -1)
    phi = v * dt / radius
    expected = v**2 / radius * (math.sin(phi / 2) / (phi / 2)) ** 2  # the chord's shortfall, module doc
    a_lat = lateral_acceleration(xy, dt)
    assert a_lat.shape == (9,)
    torch.testing.assert_close(a_lat, torch.full_like(a_lat, direction * expected), rtol=1e-9, atol=1e-12)
    assert abs(expected - v**2 / radius) / (v**2 / radius) < 1e-3  # and that is v^2 / R to 0.1 %


def test_jerk_of_a_cubic_is_exact() -> None:
    dt = 0.5
    t = torch.arange(11, dtype=torch.float64) * dt
    c, b = 0.4, -0.3
    xy = torch.stack([c * t**3 + 2.0 * t**2 + t, b * t**3], -1)
    torch.testing.assert_close(jerk(xy, dt), torch.full((8,), 6 * math.hypot(c, b), dtype=torch.float64))


def test_straight_line_has_no_lateral_acceleration_and_standing_still_none() -> None:
    t = torch.arange(11, dtype=torch.float64) * 0.5
    xy = torch.stack([3.0 * t + 0.5 * t**2, torch.zeros_like(t)], -1)
    assert lateral_acceleration(xy, 0.5).abs().max() == 0.0
    assert lateral_acceleration(torch.zeros(11, 2), 0.5).abs().max() == 0.0


def test_headings_are_held_while_standing() -> None:
    xy = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, 1.0], [0.0, 1.0]])
    h = headings_along(xy, torch.tensor(0.3))
    torch.testing.assert_close(h, torch.tensor([0.3, 0.3, math.pi / 2, math.pi / 2]))


def test_frenet_round_trip_on_an_arc() -> None:
    angle = torch.linspace(0, math.pi / 2, 200, dtype=torch.float64)
    arc = torch.from_numpy(resample((40.0 * torch.stack([torch.sin(angle), 1 - torch.cos(angle)], -1)).numpy(), 0.5))
    s = torch.tensor([5.0, 20.0, 40.0], dtype=torch.float64)
    d = torch.tensor([-1.5, 0.0, 2.0], dtype=torch.float64)
    s2, d2 = project(arc, frenet_to_xy(arc, s, d))
    torch.testing.assert_close(s2, s, atol=0.05, rtol=0)
    torch.testing.assert_close(d2, d, atol=0.01, rtol=0)
    assert REFERENCE_STEP_M == 0.5


def test_speed_and_lateral_profiles() -> None:
    times = torch.arange(11, dtype=torch.float64) * 0.5
    arc = speed_profile_arc(8.0, torch.tensor([8.0, 0.0], dtype=torch.float64), times, 1.5)
    torch.testing.assert_close(arc[0], 8.0 * times)  # holding the speed
    torch.testing.assert_close(arc[1, -1], torch.tensor(8.0 * 1.5 * (1 - math.exp(-5 / 1.5)), dtype=torch.float64))
    lat = lateral_profile(0.5, torch.tensor([3.5], dtype=torch.float64), arc, 24.0)  # [V=2, D=1, T]
    done = arc[0] >= 24.0  # at 8 m/s the move is done after 24 m (3 s)
    assert torch.all(lat[0, 0, done] == 3.5) and lat[0, 0, 0] == 0.5 and torch.all(torch.diff(lat[0, 0]) >= 0)
    assert float(lat[1, 0, -1]) < 3.5  # braking to a stop covers 11.6 m: part of the move only
