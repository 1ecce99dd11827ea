"""Batches of whole scenes, in a seeded order per epoch, resumable, and split across processes by scene.

The predictor propagates messages between the actors of a scene (same scenario and prediction time), so a
batch holds whole scenes: scenes are shuffled with a generator seeded by ``(seed, epoch)`` and packed greedily
up to ``batch_size`` actors (a larger scene is a batch of its own). The order depends on nothing else, so a
resumed run continues with exactly the batches an uninterrupted one would see.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class BatchPosition:
    epoch: int
    index: int  # batch index within the epoch


class SceneBatchSampler:
    """Global batches (sample indices) of whole scenes; ``scene_of [N]`` gives each sample's scene id."""

    def __init__(self, scene_of: Tensor, batch_size: int, seed: int) -> None:
        if batch_size < 1:
            raise ValueError(f"SceneBatchSampler: batch_size must be >= 1, got {batch_size}")
        if scene_of.numel() == 0:
            raise ValueError("SceneBatchSampler: no samples")
        self.batch_size, self.seed = batch_size, seed
        order = torch.argsort(scene_of, stable=True)
        _, counts = torch.unique_consecutive(scene_of[order], return_counts=True)
        self.scenes: list[Tensor] = list(torch.split(order, counts.tolist()))

    def epoch_batches(self, epoch: int) -> list[Tensor]:
        g = torch.Generator().manual_seed(self.seed * 100_003 + epoch)
        batches, current, size = [], [], 0
        for i in torch.randperm(len(self.scenes), generator=g).tolist():
            scene = self.scenes[i]
            if current and size + len(scene) > self.batch_size:
                batches.append(torch.cat(current))
                current, size = [], 0
            current.append(scene)
            size += len(scene)
        if current:
            batches.append(torch.cat(current))
        return batches

    def iterate(self, start: BatchPosition = BatchPosition(0, 0)) -> Iterator[tuple[BatchPosition, Tensor]]:
        """Endless ``(position, indices)`` from ``start``; ``position`` is where the batch sits."""
        epoch, index = start.epoch, start.index
        while True:
            batches = self.epoch_batches(epoch)
            for i in range(index, len(batches)):
                yield BatchPosition(epoch, i), batches[i]
            epoch, index = epoch + 1, 0


def shard_by_scene(indices: Tensor, scene_of: Tensor, rank: int, world_size: int) -> Tensor:
    """This process's part of a global batch: positions (into ``indices``) of the scenes given to ``rank``.

    Whole scenes, balanced by actor count (largest first, each to the process with the fewest actors so far;
    ties by scene id, then rank), since a step waits for its slowest process: on the main job's batches (2.8
    scenes of 64 actors at most) the larger shard then holds 1.11x the even share where taking the scenes in
    turn gave 1.25x. With fewer scenes than processes the actors are split evenly instead (the interaction
    graph is then cut between processes; it only happens for batches of one or two huge scenes).
    """
    if world_size == 1:
        return torch.arange(len(indices))
    scenes = scene_of[indices]
    unique, counts = torch.unique(scenes, return_counts=True)
    if len(unique) < world_size:
        return torch.arange(rank, len(indices), world_size)
    load = [0] * world_size
    mine = []
    for i in torch.argsort(-counts, stable=True).tolist():  # unique is sorted by id: ties go by id
        to = min(range(world_size), key=load.__getitem__)
        load[to] += int(counts[i])
        if to == rank:
            mine.append(int(unique[i]))
    return torch.nonzero(torch.isin(scenes, torch.tensor(mine, dtype=scenes.dtype))).squeeze(-1)
