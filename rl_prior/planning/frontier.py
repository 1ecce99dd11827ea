"""The progress frontier: what a forecaster's plans trade between progress and collision as the planner's
progress weight varies, and the collision they reach at a given progress (the paper compares the planners
"at equal progress": a forecaster that makes the planner bolder collides more for it, not for its forecasts).

Per scene the plan under progress weight ``w`` (the other ``CostWeights`` fixed) is

    p(w) = argmin_p  c_p - w g_p,

``c_p`` the rest of proposal ``p``'s weighted cost and ``g_p`` its progress (``-terms[p, "progress"]``). Its
progress is non-decreasing in ``w``: for ``w' > w`` the two optimality conditions added give
``(w' - w)(g_p(w) - g_p(w')) <= 0``. Re-choosing costs no new forecast nor collision test, only
``plan_metrics`` per distinct choice: the ``Plan``'s terms already hold every proposal's cost.

Summed over scenes, the frontier is one point per swept weight (``PROGRESS_WEIGHTS``): the planning metrics
(``PlanningTotals`` keys) with the weight beside them, in weight order, so in increasing progress up to one
difference: the metric's progress projects the plan back onto the route's reference line, which can differ
from the proposal's own arc length where the line bends, so its mean can dip between neighbouring weights.
``at_progress`` reads a metric off it at a target progress by linear interpolation between the two swept
weights around it; ``equal_progress`` gives the table keys of the metrics in ``EQUAL_PROGRESS_METRICS`` there
(count 0, an empty cell, where the target is outside the frontier).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from rl_prior.planning.costs import CostWeights
from rl_prior.planning.metrics import PlanningTotals, plan_metrics
from rl_prior.planning.planner import Plan, choose
from rl_prior.planning.scene import PlanningScene

PROGRESS_WEIGHTS = (0.02, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.6, 1.0)
"""The swept progress weights (``CostWeights.progress``, default 0.2), per metre of progress at 5 s."""
EQUAL_PROGRESS_METRICS = ("collision", "at_fault_collision", "l2_5s", "lateral_acceleration", "jerk")
PROGRESS_KEY = "planning_progress_5s/all"
WEIGHT_KEY = "progress_weight"
FrontierPoint = dict[str, float | int]
"""The ``planning_*`` keys of ``PlanningTotals.compute()``, plus ``WEIGHT_KEY``."""


class ProgressFrontier:
    """The frontier's totals, one ``PlanningTotals`` per swept weight (module docstring)."""

    def __init__(self, weights: CostWeights | None = None, progress_weights: Sequence[float] = PROGRESS_WEIGHTS):
        if not progress_weights or list(progress_weights) != sorted(set(progress_weights)):
            raise ValueError(f"progress frontier: the weights must be distinct and increasing, got {progress_weights}")
        if progress_weights[0] < 0:
            raise ValueError(f"progress frontier: a negative weight rewards standing still: {progress_weights}")
        base = weights or CostWeights()
        self.weights = [replace(base, progress=float(w)) for w in progress_weights]
        self.totals = [PlanningTotals() for _ in progress_weights]

    def add_scene(self, scene: PlanningScene, plan: Plan, metrics: dict[str, float | None] | None = None) -> None:
        """Re-choose ``plan``'s proposal under every swept weight and add its metrics; ``metrics``, when given,
        are those of ``plan.chosen`` already (``plan_metrics``), not computed again."""
        metrics_of: dict[int, dict[str, float | None]] = {} if metrics is None else {plan.chosen: metrics}
        for weights, totals in zip(self.weights, self.totals, strict=True):
            _, chosen = choose(plan.terms, weights, plan.first_collision)
            if chosen not in metrics_of:
                metrics_of[chosen] = plan_metrics(scene, plan.proposals.xy[chosen], plan.proposals.heading[chosen])
            totals.add_scene(metrics_of[chosen])

    def compute(self) -> list[FrontierPoint]:
        """One point per weight: its ``planning_*`` keys (the recall does not depend on the plan)."""
        points = []
        for weights, totals in zip(self.weights, self.totals, strict=True):
            keys = {k: v for k, v in totals.compute().items() if k.split("/")[-2].startswith("planning_")}
            points.append({WEIGHT_KEY: weights.progress, **keys})
        return points


def at_progress(points: Sequence[FrontierPoint], progress: float, key: str) -> float | None:
    """``key`` of the frontier ``points`` (weight order) linearly interpolated at mean progress ``progress``
    (m), on the first segment between consecutive points that holds it; None outside the frontier."""
    for a, b in zip(points, points[1:], strict=False):
        xa, xb = a.get(PROGRESS_KEY), b.get(PROGRESS_KEY)
        if xa is None or xb is None or key not in a or key not in b:
            continue
        if min(xa, xb) <= progress <= max(xa, xb):
            if xa == xb:
                return float(a[key])
            return float(a[key]) + (progress - xa) / (xb - xa) * (float(b[key]) - float(a[key]))
    if len(points) == 1 and points[0].get(PROGRESS_KEY) == progress and key in points[0]:
        return float(points[0][key])
    return None


def equal_progress(points: Sequence[FrontierPoint], progress: float) -> dict[str, float | int]:
    """The table keys ``planning_<m>_equal_progress/all`` (``m`` in ``EQUAL_PROGRESS_METRICS``) and
    ``planning_progress_weight_equal_progress/all``, read off the frontier at ``progress`` (m); their counts
    are the scenes behind them, 0 where ``progress`` is outside the frontier."""
    out: dict[str, float | int] = {}
    for metric, key in [(m, f"planning_{m}/all") for m in EQUAL_PROGRESS_METRICS] + [("progress_weight", WEIGHT_KEY)]:
        value = at_progress(points, progress, key)
        name = f"planning_{metric}_equal_progress/all"
        out[f"count/{name}"] = 0 if value is None else int(points[0].get("count/planning_collision/all", 0))
        if value is not None:
            out[name] = value
    return out
