"""Open-loop planning metrics against the logged future (the paper's Tables 2 and 4), and the
non-compliance recall of the forecasts.

Per scene, for the chosen plan ``x_t`` (the SDV's box centre, ``t = 0 .. T-1`` every ``dt``, so ``t = T-1``
is 5 s) and the scene's logged data:

- collision: 1 when the SDV's box along the plan overlaps the ground-truth box of any other actor logged at
  the same time, at some ``t = 1 .. T-1`` (up to 5 s; ``rl_prior.planning.collision``), else 0; every actor
  counts, whatever the planner saw of it. The table reports its mean over scenes, in %: the paper's
  "% of time the SDV plan collides with any other traffic participant in the ground truth, for a future
  horizon of 5 s", read as the share of plans (one per scene) that collide at some time up to 5 s.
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

import torch
from torch import Tensor

from rl_prior.planning.collision import collision_flags
from rl_prior.planning.kinematics import jerk, lateral_acceleration
from rl_prior.planning.reference import project
from rl_prior.planning.scene import PlanningScene

RECALL_MIN_ADE_M = 2.0
RECALL_MIN_FDE_M = 4.0

PLANNING_METRICS = ("collision", "l2_5s", "lateral_acceleration", "jerk", "progress_5s")


def plan_metrics(scene: PlanningScene, xy: Tensor, heading: Tensor) -> dict[str, float | None]:
    """The open-loop metrics of one plan ``xy [T, 2], heading [T]`` (SDV frame) in ``scene``; None where
    undefined (module docstring)."""
    s, _ = project(scene.reference, xy[[0, -1]].to(scene.reference.dtype))
    logged = bool(scene.sdv_logged_valid[-1])
    return {
        "collision": float(len(collision_events(scene, xy, heading)) > 0),
        "l2_5s": float(torch.linalg.vector_norm(xy[-1] - scene.sdv_logged[-1])) if logged else None,
        "lateral_acceleration": float(lateral_acceleration(xy, scene.dt).abs().mean()),
        "jerk": float(jerk(xy, scene.dt).mean()),
        "progress_5s": float(s[1] - s[0]),
    }


def collision_events(scene: PlanningScene, xy: Tensor, heading: Tensor) -> Tensor:
    """``[K, 2]`` (actor position in the scene, first step) of each actor whose ground-truth box the plan's box
    overlaps at some ``t >= 1``."""
    ego = torch.cat([xy, heading[:, None], xy.new_tensor(scene.sdv_size).expand(len(xy), 2)], -1)[None]
    flags = collision_flags(ego.float(), scene.actor_boxes[None].float(), scene.actor_valid[None])[0, 0]
    flags[:, 0] = False
    hit = flags.any(-1)
    first = flags.to(torch.int8).argmax(-1)
    return torch.stack([torch.nonzero(hit).squeeze(-1), first[hit]], -1)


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
