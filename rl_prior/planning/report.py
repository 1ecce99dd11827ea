"""The planning part of ``rl-prior evaluate``: per run, the planning columns (the paper's Tables 2 and 4)
beside the forecasting ones, the Fig. 5 view and the training curves in ``<run>/figures``; across runs, the
Fig. 6 comparison of the first two on one scene.

``evaluate.py`` calls ``PlanningReport.add_run`` once per run and ``finish`` once; the table takes
``PLANNING_COLUMNS``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from rl_prior.metrics.table import Column
from rl_prior.planning.evaluate import (
    SCENE_KEY,
    Forecaster,
    PlanningResult,
    SceneLoader,
    SceneRecord,
    evaluate_planning,
    policy_forecaster,
)
from rl_prior.planning.figures import plot_plan_comparison, plot_scene_forecasts, plot_training_curves
from rl_prior.planning.planner import PlannerConfig

if TYPE_CHECKING:
    from rl_prior.config import TrainConfig
    from rl_prior.training.data import RunData

PLANNING_COLUMNS: tuple[Column, ...] = (
    Column("collision 5s (%)", "planning_collision", "all", 100.0),
    Column("at-fault collision 5s (%)", "planning_at_fault_collision", "all", 100.0),
    Column("L2 5s (m)", "planning_l2_5s", "all"),
    Column("lat. acc. (m/s2)", "planning_lateral_acceleration", "all", 1.0, 3),
    Column("jerk (m/s3)", "planning_jerk", "all", 1.0, 3),
    Column("progress 5s (m)", "planning_progress_5s", "all"),
    Column("violator recall (%)", "recall_violator", "all", 100.0, 1),
    Column("compliant recall (%)", "recall_compliant", "all", 100.0, 1),
)
"""Planning (open-loop, vs the logged future) and non-compliance recall, as ``rl_prior.planning.metrics``
defines them."""


@dataclass
class _Run:
    name: str
    forecaster: Forecaster
    data: object
    loader: SceneLoader
    result: PlanningResult


class PlanningReport:
    """Collects the runs of one ``rl-prior evaluate`` call (module docstring)."""

    columns = PLANNING_COLUMNS

    def __init__(self, num_samples: int = 50, config: PlannerConfig | None = None) -> None:
        self.num_samples = num_samples
        self.config = config or PlannerConfig()
        self.runs: list[_Run] = []

    def add_run(
        self,
        run_dir: str | Path,
        name: str,
        policy: torch.nn.Module,
        cfg: TrainConfig,
        data: RunData,
        forecaster: Forecaster | None = None,
    ) -> dict:
        """Plan the held-out scenes of a run with its policy's samples (or ``forecaster``); writes
        ``figures/scene_forecasts.png`` and ``figures/training_curves.png``; returns the table keys."""
        forecaster = forecaster or policy_forecaster(policy, self.num_samples, seed=cfg.seed)
        loader = SceneLoader(cfg, data.cache_path)
        result = evaluate_planning(forecaster, data.samples, data.val_index, loader.load, data.grid, self.config)
        run = _Run(name, forecaster, data, loader, result)
        self.runs.append(run)
        figures = Path(run_dir) / "figures"
        if result.per_scene:
            key = _busiest_scene(run)
            record = self._record(run, key)
            plot_scene_forecasts(record, figures / "scene_forecasts.png", f"{name}: {record.scene.scenario_id}")
        plot_training_curves(run_dir, figures / "training_curves.png")
        return {**result.metrics, **{f"count/planning_skipped_{k}": v for k, v in result.skipped.items()}}

    def _record(self, run: _Run, key: int) -> SceneRecord:
        r = evaluate_planning(
            run.forecaster,
            run.data.samples,
            run.data.val_index,
            run.loader.load,
            run.data.grid,
            self.config,
            scenes={key},
            records={key},
        )
        return r.records[key]

    def finish(self, out: str | Path) -> Path | None:
        """Fig. 6 for the first two runs (``out/plan_comparison.png``) on a scene where one plan collides and
        the other does not (else one where either collides, else the first); None with fewer than two runs."""
        if len(self.runs) < 2:
            return None
        a, b = self.runs[:2]
        shared = [k for k in a.result.per_scene if k in b.result.per_scene]
        if not shared:
            return None
        hit = {k: (a.result.per_scene[k]["collision"], b.result.per_scene[k]["collision"]) for k in shared}
        key = next((k for k in shared if hit[k][0] != hit[k][1]), None)
        key = key if key is not None else next((k for k in shared if max(hit[k]) > 0), shared[0])
        records = [self._record(a, key), self._record(b, key)]
        return plot_plan_comparison(records, [a.name, b.name], Path(out) / "plan_comparison.png")


def _busiest_scene(run: _Run) -> int:
    """The scene with the most forecast actors (first on ties): the most to look at in Fig. 5."""
    from rl_prior import keys

    idx = run.data.val_index
    key = run.data.samples.get(keys.SCENARIO_INDEX)[idx] * SCENE_KEY + run.data.samples.get(keys.TIME_INDEX)[idx]
    keys_, counts = key.unique(return_counts=True)
    planned = [
        (int(c), -int(k)) for k, c in zip(keys_.tolist(), counts.tolist(), strict=True) if k in run.result.per_scene
    ]
    return -max(planned)[1]
