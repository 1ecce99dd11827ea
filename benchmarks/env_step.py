"""Overhead of ``PriorForecastEnv.step`` over calling its reward function directly.

S samples of B actors, T waypoints, on the default actor-frame grid (``RasterGrid()``, 200 x 160 pixels):
``env.step(broadcast_to_samples(td, actions))`` against ``PriorReward(grid, REACHABLE_LANES_ONLY)(actions, sample)``,
in one process, median of repeated runs. The masks are random lane bands (the reward's cost does not depend
on what the lanes look like); the context holds a history and a coarse input raster so that a copy of the
per-actor sample along S would show.

    python benchmarks/env_step.py            # S=50, B=1024, T=11
    python benchmarks/env_step.py --S 8 --B 256
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from tensordict import TensorDict

from envs import PriorForecastEnv, broadcast_to_samples
from rl_prior import keys
from rl_prior.grid import RasterGrid
from rl_prior.rewards import REACHABLE_LANES_ONLY, PriorReward


def random_samples(B: int, T: int, grid: RasterGrid, generator: torch.Generator) -> TensorDict:
    """B actors: a straight lane band of random width and offset, ground truth along it at random speed."""
    centres = grid.pixel_centers()
    offset = torch.rand(B, 1, 1, generator=generator) * 4 - 2
    half_width = torch.rand(B, 1, 1, generator=generator) * 3 + 1
    masks = (centres[..., 1] - offset).abs() < half_width  # [B, X, Y]
    speed = torch.rand(B, 1, generator=generator) * 8  # metres per waypoint
    t = torch.arange(T, dtype=torch.float32)
    future = torch.stack([speed * t, offset[:, 0].expand(B, T)], -1)
    return TensorDict(
        {
            keys.HISTORY: torch.randn(B, 10, 5, generator=generator),
            keys.HISTORY_VALID: torch.ones(B, 10, dtype=torch.bool),
            keys.RASTER: torch.rand(B, 2, 100, 80, generator=generator),
            keys.REACHABLE_MASK: masks,
            keys.FUTURE: future,
            keys.FUTURE_VALID: torch.ones(B, T, dtype=torch.bool),
        },
        batch_size=[B],
    )


def median_ms(fns: list[Callable[[], object]], repeats: int) -> list[float]:
    """Median wall time of each function; the functions take turns, so load from elsewhere hits all alike."""
    times: list[list[float]] = [[] for _ in fns]
    for fn in fns:
        fn()  # warm-up
    for _ in range(repeats):
        for fn, record in zip(fns, times, strict=True):
            start = time.perf_counter()
            fn()
            record.append((time.perf_counter() - start) * 1e3)
    return [statistics.median(t) for t in times]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--S", type=int, default=50)
    parser.add_argument("--B", type=int, default=1024)
    parser.add_argument("--T", type=int, default=11)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    generator = torch.Generator().manual_seed(0)
    grid = RasterGrid()
    sample = random_samples(args.B, args.T, grid, generator)
    reward = PriorReward(grid, REACHABLE_LANES_ONLY)
    env = PriorForecastEnv(sample, T=args.T, grid=grid, reward=reward, seed=0)
    actions = sample.get(keys.FUTURE) + 2.0 * torch.randn(args.S, args.B, args.T, 2, generator=generator)
    reset_td = env.reset(sample)
    # the env's own cost: the same step with a reward that returns precomputed values
    precomputed = reward(actions, sample)
    free_env = PriorForecastEnv(
        sample, T=args.T, grid=grid, reward=lambda w, s: precomputed if w.dim() == 4 else precomputed[0]
    )

    direct, step, free_step, reset = median_ms(
        [
            lambda: reward(actions, sample),
            lambda: env.step(broadcast_to_samples(reset_td, actions)),
            lambda: free_env.step(broadcast_to_samples(reset_td, actions)),
            lambda: env.reset(sample),
        ],
        args.repeats,
    )
    out = env.step(broadcast_to_samples(reset_td, actions))
    assert torch.equal(out["next", keys.WAYPOINT_REWARD], reward(actions, sample))  # same numbers either way

    print(f"S={args.S} B={args.B} T={args.T} grid={grid.shape} threads={args.threads} repeats={args.repeats}")
    print(f"{'what':<48} {'median ms':>10} {'ratio':>7}")
    for what, ms in (
        ("reward(actions [S,B,T,2], sample [B]) directly", direct),
        ("env.step(broadcast_to_samples(td, actions))", step),
        ("  of which the env itself (precomputed reward)", free_step),
        ("env.reset(sample [B])", reset),
    ):
        print(f"{what:<48} {ms:>10.2f} {ms / direct:>7.2f}")


if __name__ == "__main__":
    main()
