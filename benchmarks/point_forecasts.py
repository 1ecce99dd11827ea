"""Which point of a trained mixture is the forecaster's best guess: on the held-out straight moving actors of a
run's own split, or of another source (every sample held out, as ``rl-prior evaluate --data`` does), the ADE and
the signed along-track error at 5 s (+: ahead of the truth) of constant velocity, of the most likely mode's mean
(the point forecast of ``pointADE`` and of the real-data table), and of the mixture's mean (``sum_k pi_k mu^k``),
beside the run's meanADE (the metrics' 50 smooth samples, seeded) and the most likely mode's weight; mean +- s.e.
over actors.

A mixture's meanADE is at least its mean's ADE (Jensen: ``E||x - y|| >= ||E x - y||``), so a forecaster whose
spread is honest pays for it in meanADE against a deterministic baseline; the rows say how much of the gap to
constant velocity is the spread, how much the choice of point, and how much the centre.

    python benchmarks/point_forecasts.py RUN_DIR [RUN_DIR ...] [--source av2_sensor --root ../shared/data/av2]

Several runs (seeds of one row): each run's table, then, by the actors' present speed (``SPEED_BINS``), the
mean over the runs of each bin's values with the s.e. over the runs: where along the speed range the
forecaster's centre leaves the truth (a SUMO-trained one brakes fast real vehicles).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from torch import Tensor

from rl_prior import keys
from rl_prior.actions import Action
from rl_prior.baselines import BASELINES, last_velocity
from rl_prior.data.batching import SceneBatchSampler
from rl_prior.distributions import TrajectoryMixture
from rl_prior.evaluate import load_run
from rl_prior.metrics.forecasting import NUM_EVAL_SAMPLES, evaluation_samples, per_actor_metrics

SPEED = "speed m/s (present)"
SPEED_BINS: tuple[float, ...] = (0.0, 3.0, 6.0, 9.0, 12.0, float("inf"))
"""Edges of the present-speed bins of the by-speed table, m/s."""
BY_SPEED = (
    "ADE m, constant velocity",
    "ADE m, mixture mean",
    "along 5 s m, constant velocity",
    "along 5 s m, mixture mean",
    "along 5 s m, most likely mode",
    f"meanADE m ({NUM_EVAL_SAMPLES} samples)",
)


def by_speed(runs: list[dict[str, Tensor]]) -> list[str]:
    """Markdown rows: per speed bin, the actor count (of the first run; the runs score the same actors) and
    each ``BY_SPEED`` value's mean over the actors, averaged over the runs, +- the s.e. over the runs."""
    rows = ["| speed m/s | n | " + " | ".join(BY_SPEED) + " |", "| --- |" + " ---: |" * (len(BY_SPEED) + 1)]
    for lo, hi in zip(SPEED_BINS[:-1], SPEED_BINS[1:], strict=True):
        masks = [(v[SPEED] >= lo) & (v[SPEED] < hi) for v in runs]
        if not masks[0].any():
            continue
        cells = []
        for name in BY_SPEED:
            means = torch.stack([v[name][m].mean() for v, m in zip(runs, masks, strict=True)])
            se = means.std() / len(means) ** 0.5 if len(means) > 1 else torch.tensor(float("nan"))
            cells.append(
                f"{means.mean():+.2f} +- {se:.2f}" if name.startswith("along") else f"{means.mean():.2f} +- {se:.2f}"
            )
        top = "" if hi == float("inf") else f"{hi:g}"
        rows.append(f"| {lo:g}-{top} | {int(masks[0].sum())} | " + " | ".join(cells) + " |")
    return rows


@torch.no_grad()
def point_forecasts(run: Path, data_overrides: dict | None = None, seed: int = 0) -> dict[str, Tensor]:
    """Per-actor values (see the module docstring) over the held-out straight actors with a 5 s waypoint; the
    ADEs are ``per_actor_metrics``' (its ``point_ade`` of each point forecast, its ``mean_ade``)."""
    policy, cfg, data = load_run(run, data=data_overrides) if data_overrides else load_run(run)
    policy.eval()
    index = data.val_index
    generator = torch.Generator().manual_seed(seed)
    out: dict[str, list[Tensor]] = {}
    for local in SceneBatchSampler(data.scene_of[index], cfg.data.batch_size, cfg.seed).epoch_batches(0):
        batch = policy(data.samples[index[local]])
        dist = TrajectoryMixture(*(batch.get(k) for k in keys.MIXTURE_PARAMS))
        draws = evaluation_samples(dist, NUM_EVAL_SAMPLES, generator=generator)  # the metrics' smooth samples
        actor = per_actor_metrics(draws, dist, batch, data.grid, route=False)
        keep = (actor["action"] == int(Action.STRAIGHT)) & actor["has_future"] & actor["final_defined"]
        if not keep.any():
            continue
        weights = dist.logits.softmax(-1)  # [B, K]
        points = {
            "constant velocity": BASELINES["constant_velocity"](batch),
            "most likely mode": dist.deterministic_sample,
            "mixture mean": (weights[..., None, None] * dist.loc).sum(1),
        }
        future = batch.get(keys.FUTURE)
        for name, point in points.items():
            point_ade = per_actor_metrics(point[None], None, batch, data.grid, False, point)["point_ade"]
            out.setdefault(f"ADE m, {name}", []).append(point_ade[keep])
            out.setdefault(f"along 5 s m, {name}", []).append((point[:, -1, 0] - future[:, -1, 0])[keep])
        out.setdefault(f"meanADE m ({NUM_EVAL_SAMPLES} samples)", []).append(actor["mean_ade"][keep])
        out.setdefault("weight of the most likely mode", []).append(weights.max(-1).values[keep])
        out.setdefault(SPEED, []).append(last_velocity(batch.get(keys.HISTORY)).norm(dim=-1)[keep])
    if not out:
        raise ValueError(f"{run}: no held-out straight moving actor with a 5 s future")
    return {k: torch.cat(v).double() for k, v in out.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="finished run directories (runs/<experiment>/seed<S>)")
    parser.add_argument("--source", help="score on this source instead of the run's own split (all held out)")
    parser.add_argument("--root", help="the source's data root")
    args = parser.parse_args()
    overrides = None
    if args.source:
        overrides = {"source": args.source, **({"root": args.root} if args.root else {})}
    where = args.source or "the run's held-out split"
    runs = []
    for run in args.runs:
        values = point_forecasts(run, overrides)
        runs.append(values)
        print(f"{run} on {where}: straight moving actors with a 5 s future, n = {len(values[SPEED])}")
        print("| quantity | mean +- s.e. over actors |")
        print("| --- | ---: |")
        for name, v in values.items():
            print(f"| {name} | {v.mean():.2f} +- {v.std() / len(v) ** 0.5:.2f} |")
        print()
    print(f"By present speed, {len(runs)} run(s) (mean over the runs +- s.e. over them):")
    print("\n".join(by_speed(runs)))


if __name__ == "__main__":  # the sample build's workers are spawned: they import this module
    main()
