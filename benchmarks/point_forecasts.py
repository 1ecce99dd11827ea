"""Which point of a trained mixture is the forecaster's best guess: on the held-out straight moving actors of a
run's own split, or of another source (every sample held out, as ``rl-prior evaluate --data`` does), the ADE and
the signed along-track error at 5 s (+: ahead of the truth) of constant velocity, of the most likely mode's mean
(the point forecast of ``pointADE`` and of the real-data table), and of the mixture's mean (``sum_k pi_k mu^k``),
beside the run's meanADE (the metrics' 50 smooth samples, seeded) and the most likely mode's weight; mean +- s.e.
over actors.

A mixture's meanADE is at least its mean's ADE (Jensen: ``E||x - y|| >= ||E x - y||``), so a forecaster whose
spread is honest pays for it in meanADE against a deterministic baseline; the rows say how much of the gap to
constant velocity is the spread, how much the choice of point, and how much the centre.

    python benchmarks/point_forecasts.py RUN_DIR [--source av2_sensor --root ../shared/data/av2]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from torch import Tensor

from rl_prior import keys
from rl_prior.actions import Action
from rl_prior.baselines import BASELINES
from rl_prior.data.batching import SceneBatchSampler
from rl_prior.distributions import TrajectoryMixture
from rl_prior.evaluate import load_run
from rl_prior.metrics.forecasting import NUM_EVAL_SAMPLES, evaluation_samples, per_actor_metrics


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
    if not out:
        raise ValueError(f"{run}: no held-out straight moving actor with a 5 s future")
    return {k: torch.cat(v).double() for k, v in out.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a finished run directory (runs/<experiment>/seed<S>)")
    parser.add_argument("--source", help="score on this source instead of the run's own split (all held out)")
    parser.add_argument("--root", help="the source's data root")
    args = parser.parse_args()
    overrides = None
    if args.source:
        overrides = {"source": args.source, **({"root": args.root} if args.root else {})}
    values = point_forecasts(args.run, overrides)
    where = args.source or "the run's held-out split"
    print(f"{args.run} on {where}: straight moving actors with a 5 s future, n = {len(next(iter(values.values())))}")
    print("| quantity | mean +- s.e. over actors |")
    print("| --- | ---: |")
    for name, v in values.items():
        print(f"| {name} | {v.mean():.2f} +- {v.std() / len(v) ** 0.5:.2f} |")


if __name__ == "__main__":  # the sample build's workers are spawned: they import this module
    main()
