"""What the forecasts do to driving: plan every held-out scene with a forecaster's samples and score the
plans against the logged future (``rl_prior.planning.metrics``), plus the non-compliance recall.

A *forecaster* is any callable from a per-actor batch (one whole scene, ``[B]``, as the samples hold it) to
actor-frame trajectories: ``[S, B, T, 2]`` samples, or ``[B, T, 2]`` for a deterministic one (a baseline;
planned against as a single sample). ``policy_forecaster`` wraps a trained policy (50 smooth samples).
``evaluate_planning`` needs the scenarios themselves (the SDV's route, every actor's box, the signals, the
violation labels), loaded again from the run's source by ``SceneLoader``.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDictBase
from torch import Tensor

from rl_prior import keys
from rl_prior.constants import WAYPOINT_DT
from rl_prior.data.scenario import Scenario
from rl_prior.grid import RasterGrid
from rl_prior.metrics.forecasting import NUM_EVAL_SAMPLES
from rl_prior.planning.frontier import FrontierPoint, ProgressFrontier
from rl_prior.planning.metrics import PlanningTotals, covered, plan_metrics
from rl_prior.planning.planner import Plan, PlannerConfig, plan_scene
from rl_prior.planning.scene import Obstacles, PlanningScene, scene_from_scenario

if TYPE_CHECKING:
    from rl_prior.data.sources import ScenarioSource

Forecaster = Callable[[TensorDictBase], Tensor]
SCENE_KEY = 1_000_000
"""A scene's key: ``scenario_index * SCENE_KEY + time_index``."""


def policy_forecaster(policy: torch.nn.Module, num_samples: int = NUM_EVAL_SAMPLES, seed: int = 0) -> Forecaster:
    """``num_samples`` smooth samples (``TrajectoryMixture.sample_smooth``) of ``policy``, seeded per scene."""
    from rl_prior.distributions import TrajectoryMixture

    @torch.no_grad()
    def forecast(batch: TensorDictBase) -> Tensor:
        # seeded per scene, so a scene planned again (for a figure) sees the same samples
        scene = int(batch.get(keys.SCENARIO_INDEX)[0]) * SCENE_KEY + int(batch.get(keys.TIME_INDEX)[0])
        generator = torch.Generator().manual_seed(seed * 1_000_003 + scene)
        out = policy(batch)
        dist = TrajectoryMixture(*(out.get(k) for k in keys.MIXTURE_PARAMS))
        return dist.sample_smooth((num_samples,), generator=generator)

    return forecast


class GroundTruthOracle:
    """The oracle forecaster: the logged future of each actor as its one sample (``keys.FUTURE``, actor frame;
    what the recall sees). ``evaluate_planning`` plans against ``Obstacles.ground_truth`` for it: every
    actor's logged boxes, including actors that appear after the prediction time. With the truth as the
    forecast an open-loop plan should almost never collide; where it does, the planner, its proposals or
    the metric is at fault, not a forecaster."""

    def __call__(self, batch: TensorDictBase) -> Tensor:
        return batch.get(keys.FUTURE)


ORACLE = GroundTruthOracle()


def as_samples(trajectories: Tensor, batch_size: int) -> Tensor:
    """A forecaster's output as ``[S, B, T, 2]`` (a ``[B, T, 2]`` one gets ``S = 1``), checked finite."""
    if trajectories.dim() == 3:
        trajectories = trajectories[None]
    if trajectories.dim() != 4 or trajectories.shape[1] != batch_size or trajectories.shape[-1] != 2:
        raise ValueError(
            f"planning: a forecaster must return [S, B={batch_size}, T, 2], got {list(trajectories.shape)}"
        )
    if not torch.isfinite(trajectories).all():
        raise ValueError("planning: the forecaster returned non-finite trajectories")
    return trajectories


class SceneLoader:
    """Scenario index (``keys.SCENARIO_INDEX``) -> ``Scenario``, loaded from the run's source (a loaded run's
    ``RunData.source``) by the item the cache manifest lists for it (the simulator regenerates it from its
    seed); the last few are kept."""

    def __init__(self, source: ScenarioSource, cache_path: str | Path) -> None:
        import json

        self.source = source
        self.items = json.loads((Path(cache_path) / "manifest.json").read_text())["items"]
        self.load = lru_cache(maxsize=4)(self._load)

    def _load(self, index: int) -> Scenario:
        return self.source.load(self.items[index])


@dataclass
class SceneRecord:
    """One planned scene kept for the figures: the scene, the forecast samples (SDV frame boxes in
    ``obstacles``), the plan, the metrics."""

    scene: PlanningScene
    obstacles: Obstacles
    plan: Plan
    metrics: dict


@dataclass
class PlanningResult:
    """``metrics``: the table keys (``PlanningTotals.compute``); ``per_scene``: scene key -> its metrics;
    ``records``: the scenes asked for, in full, for figures; ``frontier``: the progress frontier's points
    (``rl_prior.planning.frontier``), empty unless weights were swept."""

    metrics: dict
    per_scene: dict[int, dict] = field(default_factory=dict)
    records: dict[int, SceneRecord] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    frontier: list[FrontierPoint] = field(default_factory=list)


def evaluate_planning(
    forecaster: Forecaster,
    samples: TensorDictBase,
    index: Tensor,
    load_scenario: Callable[[int], Scenario],
    grid: RasterGrid,
    config: PlannerConfig | None = None,
    scenes: Collection[int] | None = None,
    records: Collection[int] = (),
    waypoint_dt: float = WAYPOINT_DT,
    progress_weights: Sequence[float] = (),
) -> PlanningResult:
    """Plan every scene of ``samples[index]`` with ``forecaster`` and score it (module docstring).

    Scenes are the ``(scenario, time)`` pairs (keys ``SCENE_KEY``), in order, or only those in ``scenes``;
    each is one forecaster call on its actors. A scene whose SDV is not logged at the prediction time is
    skipped and counted (``skipped``). The scenes in ``records`` are returned in full, for figures. With
    ``progress_weights``, every plan is also re-chosen under each (``ProgressFrontier``): ``frontier``.
    """
    from rl_prior.metrics import per_actor_metrics

    config = config or PlannerConfig()
    frontier = ProgressFrontier(config.weights, progress_weights) if progress_weights else None
    totals = PlanningTotals()
    result = PlanningResult({}, skipped={"sdv_not_logged": 0})
    scene_key = samples.get(keys.SCENARIO_INDEX)[index] * SCENE_KEY + samples.get(keys.TIME_INDEX)[index]
    for key in torch.unique(scene_key).tolist():
        if scenes is not None and key not in scenes:
            continue
        rows = index[scene_key == key]
        batch = samples[rows]
        sc = load_scenario(key // SCENE_KEY)
        t0 = key % SCENE_KEY
        trajectories = as_samples(forecaster(batch), len(rows))
        _add_recall(totals, sc, batch, trajectories, grid, waypoint_dt, per_actor_metrics)
        if not sc.valid[sc.sdv_index, t0]:
            result.skipped["sdv_not_logged"] += 1
            continue
        scene = scene_from_scenario(sc, t0, trajectories.shape[-2], waypoint_dt)
        if isinstance(forecaster, GroundTruthOracle):
            obstacles = Obstacles.ground_truth(scene)
        else:
            obstacles = Obstacles.from_forecasts(
                scene, batch.get(keys.TRACK_INDEX), trajectories, batch.get(keys.WORLD_POSE)
            )
        plan = plan_scene(scene, obstacles, config)
        metrics = plan_metrics(scene, plan.xy, plan.heading)
        totals.add_scene(metrics)
        if frontier is not None:
            frontier.add_scene(scene, plan, metrics)
        result.per_scene[key] = metrics
        if key in records:
            result.records[key] = SceneRecord(scene, obstacles, plan, metrics)
    result.metrics = totals.compute()
    result.frontier = frontier.compute() if frontier is not None else []
    return result


def _add_recall(
    totals: PlanningTotals,
    sc: Scenario,
    batch: TensorDictBase,
    trajectories: Tensor,
    grid: RasterGrid,
    waypoint_dt: float,
    per_actor_metrics: Callable[..., dict[str, Tensor]],
) -> None:
    if not sc.violations:
        return
    m = per_actor_metrics(trajectories, None, batch, grid, route=False)
    ok = m["final_defined"]
    hit = covered(m["min_ade"], m["min_fde"])
    stride = round(waypoint_dt / sc.dt)
    horizon = stride * (trajectories.shape[-2] - 1)
    track = batch.get(keys.TRACK_INDEX).tolist()
    t0 = batch.get(keys.TIME_INDEX).tolist()
    any_violation = torch.zeros(len(track), dtype=torch.bool)
    for kind, steps in sc.violations.items():
        flag = torch.tensor([bool(steps[r, t + 1 : t + horizon + 1].any()) for r, t in zip(track, t0, strict=True)])
        totals.add_recall(f"violator_{kind}", hit[flag & ok])
        any_violation |= flag
    totals.add_recall("violator", hit[any_violation & ok])
    totals.add_recall("compliant", hit[~any_violation & ok])
