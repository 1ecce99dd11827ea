"""The closed-loop planner's collision checks between the plan's waypoints (``PlannerDriver`` in
``rl_prior.planning.closed_loop``): finer times, a margin and a time gap ahead.

Collisions are checked between the plan's 0.5 s waypoints too, with the SDV's box grown by
``COLLISION_MARGIN_M`` (0.3 m) on every side: the open-loop planner tests exact boxes at the waypoints
only. Found on the privileged floor, non-reactive, scenario 218 of the default data (the one at-fault
episode of issue 22's first 20): the SDV turned left across an oncoming car the true future showed, on a
proposal free at every waypoint and overlapping the car from 1.6 to 1.9 s (at 7-9 m/s a car moves about
its own length in 0.5 s); checked every 0.1 s it stopped instead, but with centimetres to spare, and the
next replanning step, 5 cm further along, found every proposal colliding and drove on (at fault again,
at 2.4 s); with the margin it waits, as the expert did (``tests/planning/test_closed_loop_checks.py``).
Not the controller (``moveToXY`` places the planned poses exactly), not the at-fault rule (the SDV's front
met the car: ``FRONT``), not the replay (the car had right of way and, logged, did not react to the SDV).
The collision term of ``plan_scene``'s costs is recomputed on the same proposals at the fine times
(``recheck_collisions``), every ``PRIVILEGED_COLLISION_DT`` (0.1 s, the simulation's step) against the
true boxes for the privileged forecasts, every ``FORECAST_COLLISION_DT`` (0.25 s) against the forecast
samples interpolated linearly between their waypoints (``fine_obstacles``) otherwise: at 0.25 s a car
crossing the SDV's path (its width and margin plus the car's length, >= 6.9 m) is sampled on it unless
the two close at over 27 m/s, and 50 samples at 0.1 s cost 3x as much (0.26 against 0.08 s in a dense
scene). The other terms stay the planner's.

In those checks the SDV's box also grows ahead by a time gap, ``HEADWAY_S`` (1 s) at its speed, opening
from none at the present over ``HEADWAY_RAMP_S`` (2 s; ``headway_boxes``): the plan keeps a second behind
what is ahead. A plan is free over 5 s only; ending them close behind a car at speed, it has no free
continuation when the car slows past the horizon, since the proposals' hardest braking needs
``v0 tau`` (1.5 s at the present speed) to stop. Found on the privileged floor, reactive, scenarios 221
and 230 of the default data (each met the car ahead braking after 7 s; free with the gap, at 0.95x and
0.66x the progress without it); on scenarios 200-259 at the default weight the floor's at-fault collisions
went 2 -> 0 of 60 and its progress 69.0 -> 62.0 m. SUMO's drivers keep 2.1 s (the calibrated ``tau``).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from rl_prior.data.scenario import Scenario
from rl_prior.geometry import world_to_actor, wrap_angle
from rl_prior.planning.collision import collision_hits
from rl_prior.planning.costs import COST_TERMS, collision_cost, first_collision_step
from rl_prior.planning.planner import Plan, PlannerConfig, choose, make_scene_proposals
from rl_prior.planning.proposals import Proposals
from rl_prior.planning.scene import Obstacles, PlanningScene

PRIVILEGED_COLLISION_DT = 0.1  # s between the closed-loop planner's collision checks on the true future
FORECAST_COLLISION_DT = 0.25  # s between them on forecast samples (module docstring)
COLLISION_MARGIN_M = 0.3  # m the SDV's box grows on every side in those checks (module docstring)
HEADWAY_S = 1.0  # s of time gap the SDV's box grows ahead by in those checks (module docstring)
HEADWAY_RAMP_S = 2.0  # s over which that gap opens from none at the present


def fine_obstacles(obstacles: Obstacles, r: int) -> Obstacles:
    """``obstacles`` at ``r`` times per waypoint interval: box centres and headings linearly between
    consecutive waypoints (the heading along the shorter turn), the size held; valid where both ends are."""
    boxes, valid = obstacles.boxes, obstacles.valid  # [S, A, T, 5], [S, A, T]
    T = boxes.shape[2]
    f = torch.arange(r, dtype=boxes.dtype) / r  # [r]
    a, b = boxes[:, :, :-1, None], boxes[:, :, 1:, None]  # [S, A, T-1, 1, 5]
    step = b - a
    step[..., 2] = torch.atan2(torch.sin(step[..., 2]), torch.cos(step[..., 2]))
    step[..., 3:] = 0.0
    mid = (a + f[:, None] * step).flatten(2, 3)  # [S, A, (T-1) r, 5]
    both = (valid[:, :, :-1] & valid[:, :, 1:])[..., None].expand(-1, -1, -1, r).clone()
    both[..., 0] = valid[:, :, :-1]  # at a waypoint: its own validity
    fine_valid = torch.cat([both.flatten(2, 3), valid[:, :, T - 1 :]], -1)
    fine_boxes = torch.cat([mid, boxes[:, :, T - 1 :]], 2)
    fine_boxes[~fine_valid] = 0.0
    return Obstacles(fine_boxes, fine_valid, obstacles.actor, obstacles.forecast)


def true_fine_obstacles(sc: Scenario, scene: PlanningScene, t0: int, r: int) -> Obstacles:
    """The true boxes of ``scene``'s actors (``Obstacles.ground_truth``) at ``r`` steps of ``sc`` per
    waypoint interval of ``scene`` (made from ``sc`` at step ``t0``), valid where ``sc`` has them."""
    stride = round(scene.dt / sc.dt) // r
    steps = t0 + stride * np.arange((scene.num_steps - 1) * r + 1)
    inside = steps < sc.num_steps
    st = np.clip(steps, 0, sc.num_steps - 1)
    rows = scene.actor_track.numpy()
    valid = sc.valid[rows][:, st] & inside
    xy = world_to_actor(sc.positions[rows][:, st], scene.sdv_pose)
    heading = wrap_angle(sc.headings[rows][:, st] - scene.sdv_pose[2])
    size = np.broadcast_to(sc.box_sizes[rows, None], (*heading.shape, 2))
    boxes = np.concatenate([xy, heading[..., None], size], -1)
    boxes[~valid] = 0.0
    A = len(rows)
    return Obstacles(
        torch.from_numpy(boxes)[None], torch.from_numpy(valid)[None], torch.arange(A), torch.zeros(A, dtype=torch.bool)
    )


def headway_boxes(p: Proposals, times: Tensor, length: float, width: float, headway_s: float) -> Tensor:
    """The SDV's boxes ``[P, T, 5]`` along proposals ``p`` at ``times``, each grown ahead by the distance it
    covers in ``h(t) = headway_s min(t / HEADWAY_RAMP_S, 1)`` at its speed there, ``h(t) v(t)`` (the box's
    rear held, its centre moved forward by half of it): a time gap to what is ahead that opens over the first
    ``HEADWAY_RAMP_S``, so a plan ending 5 s out close behind a car at speed counts as colliding
    (module docstring)."""
    boxes = p.boxes(length, width)
    if headway_s <= 0:
        return boxes
    speed = torch.gradient(p.s, spacing=(times.to(p.s.dtype),), dim=1)[0].clamp(min=0.0)  # [P, T]
    ahead = headway_s * (times.to(p.s.dtype) / HEADWAY_RAMP_S).clamp(max=1.0) * speed
    heading = boxes[..., 2]
    return torch.stack(
        [
            boxes[..., 0] + 0.5 * ahead * torch.cos(heading),
            boxes[..., 1] + 0.5 * ahead * torch.sin(heading),
            heading,
            boxes[..., 3] + ahead,
            boxes[..., 4],
        ],
        -1,
    )


def recheck_collisions(
    plan: Plan,
    scene: PlanningScene,
    fine: Obstacles,
    dt: float,
    planner: PlannerConfig,
    margin_m: float = 0.0,
    headway_s: float = 0.0,
) -> Plan:
    """``plan`` with its collision term counted every ``dt`` against ``fine`` (obstacles at those times,
    5 s over ``dt`` + 1 of them) on the same proposals at those times, the SDV's box grown by ``margin_m``
    on every side (the exact box against an actor within the margin at ``t = 0``) and ahead by a time gap
    ``headway_s`` (``headway_boxes``), and the proposal chosen again."""
    times = torch.arange(fine.boxes.shape[2], dtype=torch.float64) * dt
    p = make_scene_proposals(scene, planner.proposals, times)
    length, width = scene.sdv_size
    boxes = fine.boxes.to(torch.float32)
    ego = headway_boxes(p, times, length + 2 * margin_m, width + 2 * margin_m, headway_s).to(torch.float32)
    hits = collision_hits(ego, boxes, fine.valid)
    # an actor inside the margin already now would make every proposal collide (and the cheapest then is the
    # boldest): it is checked with the exact box instead
    now = hits[3] == 0
    if margin_m > 0 and bool(now.any()):
        inside = torch.zeros(fine.valid.shape[:2], dtype=torch.bool)
        inside[hits[1][now], hits[2][now]] = True
        keep = ~inside[hits[1], hits[2]]
        exact = collision_hits(p.boxes(length, width).to(torch.float32), boxes, fine.valid & inside[..., None])
        hits = tuple(torch.cat([h[keep], e]) for h, e in zip(hits, exact, strict=True))
    terms = plan.terms.clone()
    terms[:, COST_TERMS.index("collision")] = collision_cost(hits, ego.shape[0], fine.boxes.shape[0], ~fine.follower)
    # in waypoint steps, as ``plan_scene``'s: fine step k is waypoint step k / r
    r = (fine.boxes.shape[2] - 1) / (plan.proposals.xy.shape[1] - 1)
    first = first_collision_step(hits, ego.shape[0], fine.boxes.shape[0], ~fine.follower, fine.boxes.shape[2]) / r
    total, chosen = choose(terms, planner.weights, first)
    return Plan(plan.proposals, terms, total, chosen, plan.hits, first)
