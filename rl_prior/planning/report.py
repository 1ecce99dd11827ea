"""The planning part of ``rl-prior evaluate``: per run, the planning columns (the paper's Tables 2 and 4)
beside the forecasting ones, the Fig. 5 view in ``<run>/figures``
(``evaluate.py`` adds the training curves, ``rl_prior.training.curves``); across runs, the
Fig. 6 comparison of the first two trained runs on one scene, and the progress frontier of every row
(``rl_prior.planning.frontier``): its collision, at-fault collision, L2 and comfort at the first run's
progress (``EQUAL_PROGRESS_COLUMNS``: the paper's "at equal progress"), and ``progress_frontier.png``.

``evaluate.py`` calls ``PlanningReport.add_run`` once per run and ``finish`` once; the table takes
``PLANNING_COLUMNS``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from rl_prior.metrics.forecasting import NUM_EVAL_SAMPLES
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
from rl_prior.planning.figures import (
    plot_plan_comparison,
    plot_progress_frontier,
    plot_scene_forecasts,
)
from rl_prior.planning.frontier import PROGRESS_KEY, PROGRESS_WEIGHTS, equal_progress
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
EQUAL_PROGRESS_COLUMNS: tuple[Column, ...] = (
    Column("collision @ equal progress (%)", "planning_collision_equal_progress", "all", 100.0),
    Column("at-fault @ equal progress (%)", "planning_at_fault_collision_equal_progress", "all", 100.0),
    Column("L2 5s @ equal progress (m)", "planning_l2_5s_equal_progress", "all"),
    Column("progress weight @ equal progress", "planning_progress_weight_equal_progress", "all", 1.0, 3),
)
"""The planning metrics at the first run's progress, read off each row's progress frontier (empty where
that progress is outside it)."""


@dataclass
class _Run:
    name: str
    forecaster: Forecaster
    data: object
    loader: SceneLoader
    result: PlanningResult
    trained: bool


class PlanningReport:
    """Collects the runs of one ``rl-prior evaluate`` call (module docstring)."""

    columns = PLANNING_COLUMNS + EQUAL_PROGRESS_COLUMNS

    def __init__(
        self,
        num_samples: int = NUM_EVAL_SAMPLES,
        config: PlannerConfig | None = None,
        progress_weights: tuple[float, ...] = PROGRESS_WEIGHTS,
    ) -> None:
        self.num_samples = num_samples
        self.config = config or PlannerConfig()
        self.progress_weights = progress_weights
        self.runs: list[_Run] = []
        self.reference_progress: float | None = None
        """The first run's mean progress at 5 s under ``config``: where the frontiers are compared."""

    def add_run(
        self,
        run_dir: str | Path,
        name: str,
        policy: torch.nn.Module,
        cfg: TrainConfig,
        data: RunData,
        forecaster: Forecaster | None = None,
        figure_dir: str | Path | None = None,
    ) -> dict:
        """Plan the held-out scenes of a run with its policy's samples (or ``forecaster``: a baseline); writes
        ``scene_forecasts.png`` to ``figure_dir`` (default ``run_dir/figures``);
        returns the table keys, the frontier's points under ``planning_frontier``."""
        trained = forecaster is None
        forecaster = forecaster or policy_forecaster(policy, self.num_samples, seed=cfg.seed)
        loader = SceneLoader(data.source, data.cache_path)
        result = evaluate_planning(
            forecaster,
            data.samples,
            data.val_index,
            loader.load,
            data.grid,
            self.config,
            progress_weights=self.progress_weights,
        )
        run = _Run(name, forecaster, data, loader, result, trained)
        self.runs.append(run)
        if self.reference_progress is None and PROGRESS_KEY in result.metrics:
            self.reference_progress = result.metrics[PROGRESS_KEY]
        figures = Path(figure_dir) if figure_dir is not None else Path(run_dir) / "figures"
        if result.per_scene:
            key = _busiest_scene(run)
            record = self._record(run, key)
            plot_scene_forecasts(record, figures / "scene_forecasts.png", f"{name}: {record.scene.scenario_id}")
        at_reference = equal_progress(result.frontier, self.reference_progress) if result.frontier else {}
        skipped = {f"count/planning_skipped_{k}": v for k, v in result.skipped.items()}
        return {**result.metrics, **at_reference, **skipped, "planning_frontier": result.frontier}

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

    def finish(self, out: str | Path) -> list[Path]:
        """The figures across runs: ``out/progress_frontier.png`` (every row's frontier) and Fig. 6
        (``out/plan_comparison.png``, ``plot_comparison``); the paths written."""
        written = []
        frontiers = {r.name: r.result.frontier for r in self.runs if r.result.frontier}
        if frontiers:
            default = self.config.weights.progress
            written.append(
                plot_progress_frontier(frontiers, Path(out) / "progress_frontier.png", default, self.reference_progress)
            )
        if (figure := self.plot_comparison(out)) is not None:
            written.append(figure)
        return written

    def plot_comparison(self, out: str | Path) -> Path | None:
        """Fig. 6 for the first two trained runs (else the first two rows) on a scene where one plan collides
        and the other does not (else one where either collides, else the first); None with fewer than two."""
        trained = [r for r in self.runs if r.trained]
        pair = trained[:2] if len(trained) >= 2 else self.runs[:2]
        if len(pair) < 2:
            return None
        a, b = pair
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
