"""Open-loop planning metrics against the logged future (the paper's Tables 2 and 4), and the
non-compliance recall of the forecasts.

Per scene, for the chosen plan ``x_t`` (the SDV's box centre, ``t = 0 .. T-1`` every ``dt``, so ``t = T-1``
is 5 s) and the scene's logged data:

- collision (the paper's metric): 1 when the SDV's box along the plan overlaps the ground-truth box of any
  other actor logged at the same time, at some ``t = 1 .. T-1`` (up to 5 s; ``rl_prior.planning.collision``),
  else 0; every actor counts, whatever the planner saw of it. The table reports its mean over scenes, in %:
  the paper's "% of time the SDV plan collides with any other traffic participant in the ground truth, for a
  future horizon of 5 s", read as the share of plans (one per scene) that collide at some time up to 5 s.
- at-fault collision (nuPlan style): 1 when some actor's collision event (``collision_events``: the first
  step ``t >= 1`` of its overlap with the plan) is of a kind in ``AT_FAULT`` (``FRONT``, ``SIDE``), else 0;
  that is, the paper's collision without the events where the SDV, in its lane and no faster than the actor,
  is hit from behind (``CollisionKind.REAR``) or where the boxes overlap in the log already at ``t = 0``
  (``CollisionKind.ALREADY``). Why: open loop, the logged actors do not react to the plan, so a plan slower
  than the logged SDV (waiting at a red that turns green within 5 s, braking for a forecast) is driven into
  by the logged follower, which in closed loop would have braked.
- L2 at 5 s: ``||x_{T-1} - x^logged_{T-1}||`` (m); defined when the SDV is logged at 5 s.
- lateral acceleration: mean over ``t`` of ``|a_lat,t|`` (m/s^2) and jerk: mean of ``||j||`` (m/s^3), both as
  ``rl_prior.planning.kinematics`` defines them on the plan's waypoints.
- progress at 5 s: ``s(x_{T-1}) - s(x_0)``, metres along the route's reference line.

Each table value is the mean over the scenes where it is defined, with that count beside it.

Non-compliance recall: a forecast *covers* an actor when its 50 samples have minADE <= ``RECALL_MIN_ADE_M``
and minFDE <= ``RECALL_MIN_FDE_M`` (``rl_prior.metrics.forecasting`` definitions; only actors whose 5 s
waypoint is logged count). An actor sample is a *violator* when the simulator labels a violation of that
actor within ``(t_0, t_0 + 5 s]`` (``Scenario.violations``); *compliant* when it labels none there.
Recall is the covered share of each group.
"""

from __future__ import annotations

from enum import IntEnum

import torch
from torch import Tensor

from rl_prior.planning.collision import boxes_overlap, collision_flags
from rl_prior.planning.costs import pixel_lookup
from rl_prior.planning.kinematics import jerk, lateral_acceleration
from rl_prior.planning.reference import project
from rl_prior.planning.scene import PlanningScene

RECALL_MIN_ADE_M = 2.0
RECALL_MIN_FDE_M = 4.0

PLANNING_METRICS = ("collision", "at_fault_collision", "l2_5s", "lateral_acceleration", "jerk", "progress_5s")
IN_LANE_M = 1.0
"""An SDV centre this close to a centerline of the lanes ahead (``PlanningScene.lane_distance``) is in that
lane: a lane change (about 3.5 m) has not yet taken it a third of the way across."""


class CollisionKind(IntEnum):
    """The class of one collision event, at its first overlapping step ``t >= 1``; the first that applies:

    - ``ALREADY``: the actor's box overlaps the plan's at ``t = 0`` (the log's boxes overlap already, as
      the simulator's junction lanes allow): nothing the plan did.
    - ``REAR``: hit from behind: at ``t - 1`` the actor's centre is behind the SDV's rear edge
      (``x < -length/2`` in the frame of the plan's pose at ``t - 1``), the SDV is no faster than the actor
      over ``(t - 1, t]`` (displacement / dt), and the SDV's centre is in a lane ahead (``IN_LANE_M``) at
      ``t - 1`` and ``t`` (not cutting in by a lane change). nuPlan's ``ACTIVE_REAR_COLLISION``.
    - ``FRONT``: the SDV's front edge meets the actor's box at ``t`` (nuPlan's ``ACTIVE_FRONT_COLLISION``).
    - ``SIDE``: any other (a lane change into an actor, a crossing actor hit on the SDV's side, one behind
      while the SDV was faster or out of its lane).
    """

    ALREADY = 0
    REAR = 1
    FRONT = 2
    SIDE = 3


AT_FAULT = (CollisionKind.FRONT, CollisionKind.SIDE)
"""The kinds the at-fault collision metric counts."""


def plan_metrics(scene: PlanningScene, xy: Tensor, heading: Tensor) -> dict[str, float | None]:
    """The open-loop metrics of one plan ``xy [T, 2], heading [T]`` (SDV frame) in ``scene``; None where
    undefined (module docstring)."""
    s, _ = project(scene.reference, xy[[0, -1]].to(scene.reference.dtype))
    logged = bool(scene.sdv_logged_valid[-1])
    kinds = collision_events(scene, xy, heading)[:, 2].tolist()
    return {
        "collision": float(len(kinds) > 0),
        "at_fault_collision": float(any(k in AT_FAULT for k in kinds)),
        "l2_5s": float(torch.linalg.vector_norm(xy[-1] - scene.sdv_logged[-1])) if logged else None,
        "lateral_acceleration": float(lateral_acceleration(xy, scene.dt).abs().mean()),
        "jerk": float(jerk(xy, scene.dt).mean()),
        "progress_5s": float(s[1] - s[0]),
    }


def collision_events(scene: PlanningScene, xy: Tensor, heading: Tensor) -> Tensor:
    """``[K, 3]`` (actor position in the scene, first step ``t >= 1``, ``CollisionKind``) of each actor whose
    ground-truth box the plan's box overlaps at some ``t >= 1``."""
    length, width = scene.sdv_size
    ego = torch.cat([xy, heading[:, None], xy.new_tensor([length, width]).expand(len(xy), 2)], -1)
    boxes, valid = scene.actor_boxes.to(xy.dtype), scene.actor_valid
    flags = collision_flags(ego[None].float(), boxes[None].float(), valid[None])[0, 0]  # [A, T]
    already = flags[:, 0].clone()
    flags[:, 0] = False
    hit = flags.any(-1)
    actor = torch.nonzero(hit).squeeze(-1)
    t = flags[actor].to(torch.int8).argmax(-1)
    kind = torch.full_like(t, int(CollisionKind.SIDE))
    if len(actor):
        kind[_front(ego[t], boxes[actor, t])] = CollisionKind.FRONT
        kind[_rear(scene, xy, heading, boxes, valid, actor, t)] = CollisionKind.REAR
        kind[already[actor]] = CollisionKind.ALREADY
    return torch.stack([actor, t, kind], -1)


def _front(ego: Tensor, boxes: Tensor) -> Tensor:
    """``[K]`` whether the front edge of each ego box ``[K, 5]`` meets the actor box ``[K, 5]`` (a box of
    zero length on it: the separating-axis test of a segment)."""
    c, s = torch.cos(ego[:, 2]), torch.sin(ego[:, 2])
    half = ego[:, 3] / 2
    edge = torch.stack([ego[:, 0] + half * c, ego[:, 1] + half * s, ego[:, 2], torch.zeros_like(half), ego[:, 4]], -1)
    return boxes_overlap(edge, boxes)


def _rear(
    scene: PlanningScene, xy: Tensor, heading: Tensor, boxes: Tensor, valid: Tensor, actor: Tensor, t: Tensor
) -> Tensor:
    """``[K]`` whether each event is ``CollisionKind.REAR`` (its docstring)."""
    before = t - 1
    rel = boxes[actor, before, :2] - xy[before]
    h = heading[before]
    behind = rel[:, 0] * torch.cos(h) + rel[:, 1] * torch.sin(h) < -scene.sdv_size[0] / 2
    ego_speed = torch.linalg.vector_norm(xy[t] - xy[before], dim=-1)
    actor_speed = torch.linalg.vector_norm(boxes[actor, t, :2] - boxes[actor, before, :2], dim=-1)
    lane = pixel_lookup(scene.lane_distance, xy[torch.stack([before, t], -1)], scene.grid)[0]  # [K, 2]
    in_lane = (lane <= IN_LANE_M).all(-1)
    return valid[actor, before] & behind & (ego_speed <= actor_speed) & in_lane


def covered(min_ade: Tensor, min_fde: Tensor) -> Tensor:
    """Whether each actor's real future is covered by its samples (module docstring thresholds)."""
    return (min_ade <= RECALL_MIN_ADE_M) & (min_fde <= RECALL_MIN_FDE_M)


class PlanningTotals:
    """Sums and counts of the per-scene metrics and of the recall groups; ``compute`` gives the table keys
    ``"<name>/all"`` with ``"count/<name>/all"`` beside (the ``rl_prior.metrics.table.Column`` layout)."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def add(self, name: str, value: float | None, weight: int = 1) -> None:
        if value is None:
            return
        self.sums[name] = self.sums.get(name, 0.0) + value
        self.counts[name] = self.counts.get(name, 0) + weight

    def add_scene(self, metrics: dict[str, float | None]) -> None:
        for name, value in metrics.items():
            self.add(f"planning_{name}", value)

    def add_recall(self, group: str, is_covered: Tensor) -> None:
        """Actors of ``group`` (``violator``, ``violator_red_light``, ``violator_solid_line``, ``compliant``)."""
        if is_covered.numel():
            self.sums[f"recall_{group}"] = self.sums.get(f"recall_{group}", 0.0) + float(is_covered.sum())
            self.counts[f"recall_{group}"] = self.counts.get(f"recall_{group}", 0) + int(is_covered.numel())

    def compute(self) -> dict[str, float | int]:
        names = [f"planning_{m}" for m in PLANNING_METRICS] + [
            f"recall_{g}" for g in ("violator", "violator_red_light", "violator_solid_line", "compliant")
        ]
        out: dict[str, float | int] = {}
        for name in names:
            n = self.counts.get(name, 0)
            out[f"count/{name}/all"] = n
            if n:
                out[f"{name}/all"] = self.sums[name] / n
        return out
