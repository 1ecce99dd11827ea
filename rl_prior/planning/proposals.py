"""The planner's proposals: a grid of target-speed profiles x lateral offsets along the reference line.

Each proposal is a Frenet trajectory on the reference line (``rl_prior.planning.reference``) at the
forecasts' times ``t_k = k dt``, ``k = 0 .. T-1``:

- speed relaxes from the SDV's speed ``v_0`` to the target ``v*`` with time constant ``tau``:
  ``v(t) = v* + (v_0 - v*) e^{-t/tau}``, so ``s(t) = s_0 + v* t + (v_0 - v*) tau (1 - e^{-t/tau})``;
- the lateral offset moves from the SDV's ``d_0`` to the target ``d*`` along the quintic smoothstep
  ``q(u) = 10u^3 - 15u^4 + 6u^5`` over the distance travelled, ``d = d_0 + (d* - d_0) q(min((s - s_0) / L, 1))``
  with ``L = max(lateral_time v_0, min_lateral_distance)`` (a car does not slide sideways: a proposal that
  brakes completes less of its lateral move).
- With ``continue_lateral`` the lateral move starts from a lateral slope ``d'_0 = dd/ds`` and curvature
  ``d''_0`` (``lateral_profile``: the quintic through ``(d_0, d'_0, d''_0)`` to ``(d*, 0, 0)``): in closed
  loop the last plan's where the SDV now is (``lateral_derivatives``), so a move in progress goes on where
  the last plan left it. Without it every replanning step restarts the move
  from rest: in closed loop, replanned every 0.5 s, the SDV covered 3.5 % of a lane change per step (the
  smoothstep's ``q(1/6)``), 1.6 of 3.2 m in 8 s, and met the queue in the lane it was leaving (privileged
  floor, reactive, scenario 679 of the default data).

Targets: ``num_speeds`` speeds evenly from 0 to ``max(max_speed, v_0)`` and ``num_offsets`` offsets evenly in
``[-max_offset, max_offset]`` (0 included when the count is odd), every pair once (speed-major order).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from rl_prior.planning.kinematics import headings_along
from rl_prior.planning.reference import frenet_to_xy


@dataclass(frozen=True)
class ProposalConfig:
    """The proposal grid (module docstring)."""

    num_speeds: int = 20
    max_speed: float = 14.0  # m/s (50 km/h, the simulator's speed limit), or the SDV's speed when faster
    speed_time_constant: float = 1.5  # s, tau
    num_offsets: int = 15
    max_offset: float = 3.5  # m: one lane width either side of the reference line
    lateral_time: float = 3.0  # s to reach the target offset at the SDV's speed
    min_lateral_distance: float = 15.0  # m travelled to reach it at the least
    # the lateral move from the SDV's lateral slope and curvature, not from rest (module docstring): closed
    # loop; the open-loop tables plan once from the logged state and keep the move from rest
    continue_lateral: bool = False

    @property
    def num_proposals(self) -> int:
        return self.num_speeds * self.num_offsets


@dataclass
class Proposals:
    """``P`` proposals over ``T`` times: Frenet ``s, d [P, T]``, boxes' centres ``xy [P, T, 2]`` and
    ``heading [P, T]`` (the frame of the reference line), targets ``target_speed, target_offset [P]``."""

    s: Tensor
    d: Tensor
    xy: Tensor
    heading: Tensor
    target_speed: Tensor
    target_offset: Tensor

    def boxes(self, length: float, width: float) -> Tensor:
        """The SDV's box ``[P, T, 5]`` along each proposal."""
        size = self.xy.new_tensor([length, width]).expand(*self.heading.shape, 2)
        return torch.cat([self.xy, self.heading[..., None], size], -1)


def speed_profile_arc(v0: float, target: Tensor, times: Tensor, tau: float) -> Tensor:
    """``s(t) - s_0`` ``[V, T]`` of the exponential speed relaxation (module docstring)."""
    t = times[None]
    v = target[:, None]
    return v * t + (v0 - v) * tau * (1.0 - torch.exp(-t / tau))


def lateral_profile(
    d0: float,
    target: Tensor,
    travelled: Tensor,
    length: float,
    slope0: float = 0.0,
    curvature0: float = 0.0,
) -> Tensor:
    """``d`` ``[V, D, T]`` over the distance ``travelled [V, T]`` for the targets ``target [D]`` over ``length``
    metres ``L``: the quintic in ``u = min(travelled / L, 1)`` from ``(d_0, d'_0, d''_0)`` (offset, slope
    ``dd/ds`` and curvature ``d^2d/ds^2``: ``slope0``, ``curvature0``) to ``(d*, 0, 0)`` at ``u = 1``,

        ``d(u) = d_0 + (d* - d_0) q(u) + d'_0 L h_1(u) + d''_0 L^2 h_2(u)``,
        ``q = 10u^3 - 15u^4 + 6u^5``, ``h_1 = u (1 - u)^3 (1 + 3u)``, ``h_2 = u^2 (1 - u)^3 / 2``

    (``h_1`` has slope 1 at ``u = 0``, ``h_2`` curvature 1, and both vanish with their first two derivatives
    at ``u = 1``; from rest, the smoothstep alone, bit for bit)."""
    u = (travelled / length).clamp(max=1.0)[:, None, :]
    q = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    d = d0 + (target[None, :, None] - d0) * q
    if slope0 or curvature0:
        rest = (1.0 - u) ** 3
        d = d + rest * (slope0 * length * u * (1.0 + 3.0 * u) + curvature0 * length**2 * 0.5 * u**2)
    return d


def lateral_length(v0: float, config: ProposalConfig) -> float:
    """``L = max(lateral_time v_0, min_lateral_distance)``: the metres a lateral move takes (module docstring)."""
    return max(config.lateral_time * v0, config.min_lateral_distance)


def lateral_derivatives(
    d0: float, target: Tensor, travelled: Tensor, length: float, slope0: float = 0.0, curvature0: float = 0.0
) -> tuple[Tensor, Tensor]:
    """The slope ``dd/ds`` and curvature ``d^2d/ds^2`` of ``lateral_profile`` (same arguments, ``target`` and
    ``travelled`` of one shape) at ``travelled``: ``(D q' + d'_0 L h_1' + d''_0 L^2 h_2') / L`` and
    ``(D q'' + d'_0 L h_1'' + d''_0 L^2 h_2'') / L^2`` with ``D = d* - d_0``, both 0 once the move is done."""
    u = (travelled / length).clamp(max=1.0)
    D, p, c = target - d0, slope0 * length, curvature0 * length**2
    q1, q2 = 30.0 * u**2 * (1.0 - u) ** 2, 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    h1_1, h1_2 = 1.0 - 18.0 * u**2 + 32.0 * u**3 - 15.0 * u**4, -36.0 * u + 96.0 * u**2 - 60.0 * u**3
    h2_1, h2_2 = u - 4.5 * u**2 + 6.0 * u**3 - 2.5 * u**4, 1.0 - 9.0 * u + 18.0 * u**2 - 10.0 * u**3
    done = u >= 1.0
    slope = torch.where(done, 0.0, (D * q1 + p * h1_1 + c * h2_1) / length)
    curvature = torch.where(done, 0.0, (D * q2 + p * h1_2 + c * h2_2) / length**2)
    return slope, curvature


def make_proposals(
    line: Tensor,
    s0: float,
    d0: float,
    v0: float,
    heading0: float,
    times: Tensor,
    config: ProposalConfig,
    lateral0: tuple[float, float] = (0.0, 0.0),
) -> Proposals:
    """The grid of proposals on ``line [N, 2]`` from the SDV's Frenet state ``(s0, d0)``, speed ``v0`` and
    heading ``heading0`` (held while a proposal stands still); ``lateral0``, the SDV's lateral slope and
    curvature on the line, is read where ``config.continue_lateral``."""
    dtype = line.dtype
    speeds = torch.linspace(0.0, max(config.max_speed, v0), config.num_speeds, dtype=dtype)
    offsets = torch.linspace(-config.max_offset, config.max_offset, config.num_offsets, dtype=dtype)
    times = times.to(dtype)
    travelled = speed_profile_arc(v0, speeds, times, config.speed_time_constant)  # [V, T]
    length = lateral_length(v0, config)
    slope0, curvature0 = lateral0 if config.continue_lateral else (0.0, 0.0)
    lateral = lateral_profile(d0, offsets, travelled, length, slope0, curvature0)  # [V, D, T]
    V, D = len(speeds), len(offsets)
    s = (s0 + travelled)[:, None].expand(V, D, -1).reshape(V * D, -1)
    d = lateral.reshape(V * D, -1)
    xy = frenet_to_xy(line, s, d)
    heading = headings_along(xy, torch.full((V * D,), heading0, dtype=dtype), min_step=0.05)
    return Proposals(
        s=s,
        d=d,
        xy=xy,
        heading=heading,
        target_speed=speeds[:, None].expand(V, D).reshape(-1),
        target_offset=offsets[None].expand(V, D).reshape(-1),
    )
