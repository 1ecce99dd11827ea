"""Data-parallel training (``torchrun``): process group setup, global counts, and per-actor noise.

Each process takes whole scenes of every global batch (``rl_prior.data.batching.shard_by_scene``); losses are
summed over its actors and divided by the global count, so after DDP averages the gradients they equal the gradient of
the global-batch mean. The samples of the prior estimator use noise drawn for the whole global batch from a
generator seeded by ``(seed, step)`` and picked by each actor's position in it, so every actor gets the same
samples whatever the number of processes: a 2-process run reproduces a 1-process run.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import Tensor

from rl_prior.distributions import TrajectoryMixture
from rl_prior.objectives.estimators import stratified_modes


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(device: torch.device) -> DistInfo:
    """Join the ``torchrun`` process group when ``WORLD_SIZE > 1`` (gloo on CPU, nccl on CUDA)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return DistInfo()
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return DistInfo(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def global_sum(x: Tensor, info: DistInfo) -> Tensor:
    if info.world_size == 1:
        return x
    x = x.clone()
    dist.all_reduce(x)
    return x


class GlobalNoiseSampler:
    """The S samples per actor of the prior estimator, with noise fixed per actor across processes.

    ``set_batch(step, global_batch_size)`` before each step; ``draw(dist, positions, S, stratified)`` then
    gives the samples of the actors at ``positions`` of the global batch, and the mode each was drawn from.
    """

    def __init__(self, seed: int) -> None:
        self.seed = seed
        self.step = 0
        self.global_batch = 0

    def set_batch(self, step: int, global_batch_size: int) -> None:
        self.step, self.global_batch = step, global_batch_size

    def draw(
        self, dist_: TrajectoryMixture, positions: Tensor, num_samples: int, stratified: bool
    ) -> tuple[Tensor, Tensor]:
        """``(samples [S, B, T, 2], modes [S, B])``; ``stratified``: ``S / K`` samples from every mode
        (``TrajectoryMixture.sample_stratified``, no gradient), else ``S`` samples of the mixture, reparameterised
        (differentiable in the means and covariances, not in the mode: the relaxation's; the loop draws
        REINFORCE's under ``no_grad``)."""
        g = torch.Generator(device=dist_.loc.device).manual_seed(self.seed * 1_000_003 + self.step)
        pos = positions.to(dist_.loc.device)
        k, t = dist_.num_modes, dist_.num_waypoints
        kw = {"dtype": dist_.loc.dtype, "device": dist_.loc.device, "generator": g}
        if stratified:
            n = num_samples // k
            eps = torch.randn((n, self.global_batch, k, t, 2), **kw)[:, pos]
            modes = stratified_modes(n * k, k).to(pos.device)[:, None].expand(n * k, len(pos))
            return dist_.sample_stratified(n, eps=eps), modes
        u = torch.rand((num_samples, self.global_batch), **kw)[:, pos]
        eps = torch.randn((num_samples, self.global_batch, t, 2), **kw)[:, pos]
        return dist_.sample_from_noise(u, eps), dist_.modes_from_uniform(u)
