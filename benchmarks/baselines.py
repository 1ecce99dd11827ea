"""Baselines beside trained rows: constant velocity and constant velocity along the lane vs trained runs.

For each run directory (default: the main job's ``runs/reinforce_reach_route`` and ``runs/mtp_only``; trained
first when ``--train`` is given and the checkpoint is missing, with the default config: 300 steps, the
default data and seed) the trained policy is evaluated on its held-out scenarios (50 smooth samples per
actor) and the baselines on the same actors (``rl_prior.baselines``). Prints, per action (straight / left /
right, with the actor counts), FLE, meanADE, minADE and the point forecast's ADE, then each trained row's
figures as ratios to the constant-velocity ADE of the same cell (the issue's targets: minADE <= 0.5,
point ADE <= 0.8, meanADE <= 1.5).

Run (repo root): ``python benchmarks/baselines.py --train``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from rl_prior.actions import MOVING_ACTIONS
from rl_prior.baselines import evaluate_baselines, fallback_note
from rl_prior.evaluate import load_run
from rl_prior.metrics.evaluation import evaluate_policy
from rl_prior.training.loop import CHECKPOINT

METRICS = (
    ("FLE %", "fle", 100.0),
    ("meanADE", "mean_ade", 1.0),
    ("minADE", "min_ade", 1.0),
    ("pointADE", "point_ade", 1.0),
)
CELLS = (*(a.label for a in MOVING_ACTIONS), "all")


def _value(result: dict, metric: str, cell: str, scale: float = 1.0) -> str:
    n = result.get(f"count/{metric}/{cell}", 0)
    return f"{scale * result[f'{metric}/{cell}']:.2f}" if n else "-"


def table(rows: dict[str, dict]) -> str:
    """Markdown: one row per model, per cell the four metrics, then the actor count of the cell."""
    header = ["model"] + [f"{m} {c}" for c in CELLS for m, _, _ in METRICS] + [f"n {c}" for c in CELLS]
    lines = ["| " + " | ".join(header) + " |", "| --- |" + " ---: |" * (len(header) - 1)]
    for name, r in rows.items():
        cells = [_value(r, metric, c, scale) for c in CELLS for _, metric, scale in METRICS]
        counts = [f"{r[f'count/mean_ade/{c}']} (FLE {r[f'count/fle/{c}']})" for c in CELLS]
        lines.append("| " + " | ".join([name, *cells, *counts]) + " |")
    return "\n".join(lines)


def ratios(rows: dict[str, dict], reference: dict) -> str:
    """Each row's meanADE, minADE and point ADE over the reference's (constant velocity) ADE, per cell."""
    header = ["model"] + [f"{m}/CV {c}" for c in CELLS for m in ("meanADE", "minADE", "pointADE")]
    lines = ["| " + " | ".join(header) + " |", "| --- |" + " ---: |" * (len(header) - 1)]
    for name, r in rows.items():
        cells = []
        for c in CELLS:
            cv = reference.get(f"mean_ade/{c}")
            for metric in ("mean_ade", "min_ade", "point_ade"):
                ok = cv and r.get(f"count/{metric}/{c}", 0)
                cells.append(f"{r[f'{metric}/{c}'] / cv:.2f}" if ok else "-")
        lines.append("| " + " | ".join([name, *cells]) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="*", default=["runs/reinforce_reach_route", "runs/mtp_only"])
    parser.add_argument("--train", action="store_true", help="train a run (default config) whose checkpoint is missing")
    parser.add_argument("--samples", type=int, default=50)
    parser.add_argument(
        "--reuse-metrics",
        action="store_true",
        help="read a run's metrics.json (its own end-of-training evaluation: the same function, seed and split) "
        "instead of evaluating it again",
    )
    args = parser.parse_args()
    rows, baselines, split = {}, {}, None
    for run in args.runs:
        if args.train and not (Path(run) / CHECKPOINT).is_file():
            experiment = Path(run).name
            cmd = [sys.executable, "-m", "rl_prior.cli", "train", f"experiment={experiment}", f"run_dir={run}"]
            subprocess.run([*cmd, "progress=false"], check=True)
        policy, cfg, data = load_run(run)
        this_split = (data.cache_path, tuple(data.val_index.tolist()))
        if split is not None and this_split != split:
            raise ValueError(f"{run}: a different held-out split from {args.runs[0]}; compare runs on the same data")
        split = this_split
        saved = Path(run) / "metrics.json"
        if args.reuse_metrics and saved.is_file() and saved.stat().st_mtime >= (Path(run) / CHECKPOINT).stat().st_mtime:
            rows[cfg.experiment] = json.loads(saved.read_text())
        else:
            rows[cfg.experiment] = evaluate_policy(
                policy, data.samples, data.val_index, data.scene_of, data.grid, args.samples, cfg.data.batch_size
            )
        if not baselines:
            baselines = evaluate_baselines(data.samples, data.val_index, data.grid)
        print(f"{run}: {cfg.experiment}, {cfg.optim.steps} steps, seed {cfg.seed}, data {cfg.data.source}", flush=True)
    rows = {**baselines, **rows}
    print(f"\nheld-out split: {len(split[1])} samples of {split[0]}; {args.samples} samples per actor\n")
    print(table(rows))
    print(fallback_note(baselines) + "\n")
    print(ratios(rows, baselines["constant_velocity"]))


if __name__ == "__main__":
    main()
