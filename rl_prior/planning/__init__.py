"""What the forecasts do to driving: a sampling-based SDV planner on forecast samples, the paper's open-loop
planning metrics, the non-compliance recall, and the planning figures.

- ``reference``: the route's centerlines as one reference line, Frenet coordinates on it.
- ``proposals``: the grid of target-speed profiles x lateral offsets along it.
- ``collision``: oriented-box overlap, vectorised (separating axes), and its shapely reference.
- ``kinematics``: lateral acceleration and jerk, as the costs and the metrics define them.
- ``scene``: one scene in the SDV frame; the obstacles from any forecaster's samples.
- ``costs`` / ``planner``: the cost terms and the lowest expected-cost proposal.
- ``metrics``: open-loop metrics against the logged future (the paper's collision % and an at-fault one, by
  ``CollisionKind``); non-compliance recall.
- ``frontier``: every plan re-chosen under swept progress weights; the metrics at a given progress (the
  paper's "at equal progress").
- ``evaluate`` / ``report``: every held-out scene of a run, with any forecaster or the ground-truth ``ORACLE``;
  the ``rl-prior evaluate`` columns and figures.
- ``closed_loop`` / ``closed_loop_metrics`` / ``closed_loop_figures``: the planner driving the SDV in the live
  SUMO simulation (``rl-prior drive``), its per-episode metrics and figures.
"""

from rl_prior.planning.evaluate import ORACLE, Forecaster, SceneLoader, evaluate_planning, policy_forecaster
from rl_prior.planning.planner import Plan, PlannerConfig, plan_scene
from rl_prior.planning.report import PLANNING_COLUMNS, PlanningReport
from rl_prior.planning.scene import Obstacles, PlanningScene, scene_from_scenario

__all__ = [
    "ORACLE",
    "PLANNING_COLUMNS",
    "Forecaster",
    "Obstacles",
    "Plan",
    "PlannerConfig",
    "PlanningReport",
    "PlanningScene",
    "SceneLoader",
    "evaluate_planning",
    "plan_scene",
    "policy_forecaster",
    "scene_from_scenario",
]
