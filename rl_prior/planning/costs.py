"""The planner's cost terms, each ``[P]`` over the proposals, and their weighted sum.

With forecast samples ``s = 1..S`` (equal weight ``1/S``, as in the paper) and times ``t = 1..T-1`` (the
present ``t = 0`` is where the SDV already is):

- collision: the expected number of actors hit, ``sum_a (1/S) sum_s [exists t: box_p(t) overlaps box_a^s(t)]``
  (a ground-truth actor's S copies are equal, so it counts 0 or 1), over the actors not following the SDV
  (``Obstacles.follower``: one driving into it from behind is at fault, and fleeing it must not push the
  SDV through a red light);
- progress: ``-(s_p(T-1) - s_0)``, metres along the reference line (a reward, hence negative);
- lateral acceleration: mean ``|a_lat|`` (``rl_prior.planning.kinematics``), m/s^2;
- jerk: mean ``||j||``, m/s^3;
- drivable area: the share of waypoints whose centre is off the vehicle lanes (or off ``PLANNING_GRID``);
- wrong way: the share of waypoints whose centre is off the lanes ahead in the SDV's direction (an oncoming
  lane, another approach's connector: drivable, but not the SDV's to drive);
- lane: mean distance (m) of the waypoints to the nearest centerline of the lanes ahead in the SDV's
  direction (driving inside a lane; an oncoming lane is not one);
- solid line: 1 when the path of the box centre (each step cut in ``SOLID_SUBSTEPS``) meets a solid marking
  after ``t = 0`` and did not start on one (crossing it is what the marking forbids);
- route: mean ``|d_p(t)|`` (m), the offset from the route's reference line (staying on the route's lane);
- red light: 1 when the front of the SDV's box (the middle of its front edge) is on a lane a red light
  governs at some waypoint and was not at ``t = 0`` (entering such a lane is what a red forbids: the
  front crossing the stop line; the state is the one at the prediction time).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor

from rl_prior.grid import RasterGrid, flat_pixel_index
from rl_prior.planning.collision import collision_hits
from rl_prior.planning.kinematics import jerk, lateral_acceleration
from rl_prior.planning.proposals import Proposals
from rl_prior.planning.scene import Obstacles, PlanningScene

COST_TERMS = (
    "collision",
    "progress",
    "lateral_acceleration",
    "jerk",
    "drivable_area",
    "wrong_way",
    "lane",
    "route",
    "solid_line",
    "red_light",
)
SOLID_SUBSTEPS = 8


@dataclass(frozen=True)
class CostWeights:
    """The weight of each term of ``COST_TERMS`` in the total."""

    collision: float = 100.0
    progress: float = 0.2
    lateral_acceleration: float = 1.0
    jerk: float = 0.2
    drivable_area: float = 30.0
    wrong_way: float = 30.0
    lane: float = 2.0
    route: float = 0.3
    solid_line: float = 20.0
    red_light: float = 50.0

    def vector(self) -> Tensor:
        values = asdict(self)
        return torch.tensor([values[t] for t in COST_TERMS], dtype=torch.float64)


def collision_cost(hits: tuple[Tensor, ...], num_proposals: int, num_samples: int, counted: Tensor) -> Tensor:
    """Expected actors hit ``[P]`` from ``collision_hits`` ``(p, s, a, t)`` of ``num_proposals`` proposals x
    ``num_samples`` samples, over the actors ``counted [A]`` (module docstring): a pair counts from t >= 1."""
    p, s, a, t = hits
    later = t >= 1
    hit = torch.zeros(num_proposals, num_samples, counted.shape[0], dtype=torch.uint8, device=counted.device)
    hit[p[later], s[later], a[later]] = 1  # [P, S, A]: any t >= 1
    return hit.to(torch.float32).mean(1).to(torch.float64) @ counted.to(torch.float64)


def first_collision_step(
    hits: tuple[Tensor, ...], num_proposals: int, num_samples: int, counted: Tensor, num_steps: int
) -> Tensor:
    """The expected step of each proposal's first collision ``[P]`` (float64): per forecast sample, the
    earliest ``t >= 1`` at which a ``counted [A]`` actor overlaps (``num_steps`` where none does), averaged
    over the ``num_samples`` samples; from ``collision_hits``' ``(p, s, a, t)``. ``choose`` reads it when
    every proposal collides."""
    p, s, a, t = hits
    keep = (t >= 1) & counted[a]
    first = torch.full((num_proposals * num_samples,), num_steps, dtype=torch.int64, device=counted.device)
    first.scatter_reduce_(0, p[keep] * num_samples + s[keep], t[keep].to(torch.int64), "amin")
    return first.view(num_proposals, num_samples).to(torch.float64).mean(1)


def pixel_lookup(field: Tensor, points: Tensor, grid: RasterGrid) -> tuple[Tensor, Tensor]:
    """``(field [X, Y] at points [..., T, 2], in_extent [..., T])`` (SDV frame; clamped to the grid's edge)."""
    flat, in_extent = flat_pixel_index(points.unsqueeze(-3), grid)  # one "actor": the scene's grid
    return field.reshape(-1)[flat].squeeze(-2), in_extent.squeeze(-2)


def lookup(mask: Tensor, points: Tensor, grid: RasterGrid) -> Tensor:
    """``mask [X, Y]`` at ``points [..., T, 2]`` (SDV frame), False off the grid."""
    value, in_extent = pixel_lookup(mask, points, grid)
    return value & in_extent


def map_costs(proposals: Proposals, scene: PlanningScene) -> tuple[Tensor, ...]:
    """``(drivable_area, wrong_way, lane, solid_line, red_light)`` costs ``[P]`` (module docstring)."""
    points = proposals.xy[:, 1:]
    off = (~lookup(scene.drivable, points, scene.grid)).to(torch.float64).mean(-1)
    wrong = (~lookup(scene.ahead, points, scene.grid)).to(torch.float64).mean(-1)
    lane = pixel_lookup(scene.lane_distance, points, scene.grid)[0].to(torch.float64).mean(-1)
    h = proposals.heading
    front = proposals.xy + 0.5 * scene.sdv_size[0] * torch.stack([torch.cos(h), torch.sin(h)], -1)
    on_red = lookup(scene.red, front, scene.grid)
    red = (on_red[:, 1:].any(-1) & ~on_red[:, 0]).to(torch.float64)
    frac = torch.arange(SOLID_SUBSTEPS, dtype=proposals.xy.dtype) / SOLID_SUBSTEPS
    a, b = proposals.xy[:, :-1, None], proposals.xy[:, 1:, None]
    path = (a + frac[:, None] * (b - a)).flatten(1, 2)  # [P, (T-1) * SOLID_SUBSTEPS, 2], from t = 0
    on_solid = lookup(scene.solid, path, scene.grid)
    solid = (on_solid[:, 1:].any(-1) & ~on_solid[:, 0]).to(torch.float64)
    return off, wrong, lane, solid, red


def cost_terms(proposals: Proposals, scene: PlanningScene, obstacles: Obstacles) -> tuple[Tensor, Tensor]:
    """``(terms [P, len(COST_TERMS)], collision_hits)`` of every proposal (module docstring); the hits are
    ``collision_hits``' sparse ``(p, s, a, t)`` (``flags_from_hits`` densifies them)."""
    ego = proposals.boxes(*scene.sdv_size).to(torch.float32)
    hits = collision_hits(ego, obstacles.boxes.to(torch.float32), obstacles.valid)
    P, S = ego.shape[0], obstacles.boxes.shape[0]
    drivable, wrong, lane, solid, red = map_costs(proposals, scene)
    terms = torch.stack(
        [
            collision_cost(hits, P, S, ~obstacles.follower),
            -(proposals.s[:, -1] - proposals.s[:, 0]),
            lateral_acceleration(proposals.xy, scene.dt).abs().mean(-1),
            jerk(proposals.xy, scene.dt).mean(-1),
            drivable,
            wrong,
            lane,
            proposals.d[:, 1:].abs().mean(-1),
            solid,
            red,
        ],
        -1,
    )
    return terms, hits
