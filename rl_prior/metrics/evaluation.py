"""The held-out evaluation of a policy: forecasting metrics over whole scenes, with a fixed sampling seed.

``evaluate_policy`` is what training's periodic and final evaluations and the ``evaluate`` CLI
(``rl_prior.evaluate``, which also loads a trained run) both call; it sits below training, so training needs
no CLI module.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase
from torch import Tensor

from rl_prior import keys
from rl_prior.actions import MOVING_ACTIONS
from rl_prior.data import SampleDataset
from rl_prior.data.batching import SceneBatchSampler
from rl_prior.distributions import TrajectoryMixture
from rl_prior.grid import RasterGrid
from rl_prior.metrics.figure import plot_batch_actor
from rl_prior.metrics.forecasting import NUM_EVAL_SAMPLES, ForecastMetrics, evaluation_samples


@torch.no_grad()
def evaluate_policy(
    policy: torch.nn.Module,
    samples: TensorDictBase | SampleDataset,
    index: Tensor,
    scene_of: Tensor,
    grid: RasterGrid,
    num_samples: int = NUM_EVAL_SAMPLES,
    batch_size: int = 64,
    device: torch.device | str = "cpu",
    seed: int = 0,
    figures: int = 0,
    figure_dir: str | Path | None = None,
    credit: str | None = None,
) -> dict[str, float | int]:
    """Metrics of ``policy`` on ``samples[index]``, batched by whole scenes, with a fixed sampling seed; with
    ``figures > 0`` also that many forecast figures (moving actors of the first batch) in ``figure_dir``."""
    metrics = forecast_metrics(
        policy, samples, index, scene_of, grid, num_samples, batch_size, device, seed,
        figures=figures, figure_dir=figure_dir, credit=credit,
    )  # fmt: skip
    return metrics.compute()  # part=None: one sample stream over all batches (the digits README and BENCHMARKS print)


@torch.no_grad()
def forecast_metrics(
    policy: torch.nn.Module,
    samples: TensorDictBase | SampleDataset,
    index: Tensor,
    scene_of: Tensor,
    grid: RasterGrid,
    num_samples: int = NUM_EVAL_SAMPLES,
    batch_size: int = 64,
    device: torch.device | str = "cpu",
    seed: int = 0,
    part: tuple[int, int] | None = None,
    figures: int = 0,
    figure_dir: str | Path | None = None,
    credit: str | None = None,
) -> ForecastMetrics:
    """``evaluate_policy``'s accumulated ``ForecastMetrics``, before ``compute``.

    ``part=(p, parts)``: only the scene batches ``i`` with ``i % parts == p``, each batch's samples drawn from a
    generator seeded by ``(seed, i)`` instead of one stream over all batches, so the ``totals`` of the parts
    ``0 .. parts-1`` add up to those of ``part=(0, 1)`` (what data-parallel processes share out). ``None``: every
    batch from one stream seeded by ``seed`` (``evaluate_policy``'s samples).
    """
    if part is not None and not 0 <= part[0] < part[1]:
        raise ValueError(f"forecast_metrics: part must be (p, parts) with 0 <= p < parts, got {part}")
    was_training = policy.training
    policy.eval()
    metrics = ForecastMetrics(grid)
    generator = torch.Generator(device=device).manual_seed(seed)
    for i, local in enumerate(SceneBatchSampler(scene_of[index], batch_size, seed).epoch_batches(0)):
        if part is not None:
            if i % part[1] != part[0]:
                continue
            generator.manual_seed(seed * 1_000_003 + i)
        batch = policy(samples[index[local]].to(device))
        dist = TrajectoryMixture(*(batch.get(k) for k in keys.MIXTURE_PARAMS))
        samples_ = evaluation_samples(dist, num_samples, generator=generator)
        metrics.update(samples_, dist, batch)
        if figures > 0 and figure_dir is not None:
            moving = torch.isin(batch.get(keys.ACTION_LABEL), torch.tensor([int(a) for a in MOVING_ACTIONS]))
            for i_actor in torch.nonzero(moving).squeeze(-1)[:figures].tolist():
                path = Path(figure_dir) / f"forecast_{i_actor:03d}.png"
                plot_batch_actor(batch, samples_, i_actor, grid, path, credit=credit)
            figures = 0
    policy.train(was_training)
    return metrics
