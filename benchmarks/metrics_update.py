"""Cost of ``ForecastMetrics.update`` against drawing the samples it is computed on.

S smooth samples of B actors, K modes, T waypoints, on the default actor-frame grid (``RasterGrid()``, 200 x 160
pixels), in one process, median of interleaved runs. The baseline is ``evaluation_samples(dist)`` (the 50
smooth samples every evaluation draws anyway); the reachable-lanes reward on the same samples is shown for
scale (it does the same mask lookups as the route metrics, at every waypoint).

    python -m benchmarks.metrics_update            # S=50, B=1024, K=16, T=11
    python -m benchmarks.metrics_update --B 256
"""

from __future__ import annotations

import argparse

import torch

from benchmarks.env_step import median_ms, random_samples
from rl_prior import keys
from rl_prior.actions import Action
from rl_prior.distributions import TrajectoryMixture
from rl_prior.grid import RasterGrid
from rl_prior.metrics import ForecastMetrics, evaluation_samples
from rl_prior.rewards import REACHABLE_LANES_ONLY, PriorReward


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--S", type=int, default=50)
    parser.add_argument("--B", type=int, default=1024)
    parser.add_argument("--K", type=int, default=16)
    parser.add_argument("--T", type=int, default=11)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    generator = torch.Generator().manual_seed(0)
    grid = RasterGrid()
    batch = random_samples(args.B, args.T, grid, generator)
    batch.set(keys.ROUTE_MASK, batch.get(keys.REACHABLE_MASK).roll(20, dims=-1))
    batch.set(keys.ACTION_LABEL, torch.randint(int(Action.UNKNOWN), int(Action.STATIONARY) + 1, (args.B,)))
    future = batch.get(keys.FUTURE)
    loc = future.unsqueeze(1) + torch.randn(args.B, args.K, args.T, 2, generator=generator)
    tril = torch.diag_embed(0.5 + torch.rand(args.B, args.K, args.T, 2, generator=generator))
    dist = TrajectoryMixture(torch.randn(args.B, args.K, generator=generator), loc, tril)
    samples = evaluation_samples(dist, args.S)
    metrics = ForecastMetrics(grid)
    no_route = ForecastMetrics(grid, route=False)
    reward = PriorReward(grid, REACHABLE_LANES_ONLY)

    sample_ms, update_ms, no_dist_ms, no_route_ms, reward_ms = median_ms(
        [
            lambda: evaluation_samples(dist, args.S),
            lambda: metrics.update(samples, dist, batch),
            lambda: metrics.update(samples, None, batch),
            lambda: no_route.update(samples, dist, batch),
            lambda: reward(samples, batch),
        ],
        args.repeats,
    )
    sizes = f"S={args.S} B={args.B} K={args.K} T={args.T} grid={grid.shape}"
    print(f"{sizes} threads={args.threads} repeats={args.repeats}")
    print(f"{'what':<52} {'median ms':>10} {'ratio':>7}")
    for what, ms in (
        ("evaluation_samples(dist) (baseline)", sample_ms),
        ("ForecastMetrics.update(samples, dist, batch)", update_ms),
        ("  without the NLLs (dist=None)", no_dist_ms),
        ("  without route precision/recall", no_route_ms),
        ("PriorReward(grid, REACHABLE_LANES_ONLY)(samples, batch), for scale", reward_ms),
    ):
        print(f"{what:<52} {ms:>10.2f} {ms / sample_ms:>7.2f}")


if __name__ == "__main__":
    main()
