"""The training data of a run: the configured source's sample cache, split by scenario."""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor

from rl_prior import keys
from rl_prior.config import TrainConfig
from rl_prior.data import SampleConfig, SampleDataset, ScenarioSource, build_cache
from rl_prior.data.splits import split_samples
from rl_prior.grid import RasterGrid
from rl_prior.models import scene_ids


@dataclass
class RunData:
    """The cached samples split by scenario into training and held-out sets."""

    samples: SampleDataset  # all samples, memory-mapped; ``samples[index]`` is a decoded batch [len(index)]
    train_index: Tensor  # [N_train] sample indices
    val_index: Tensor  # [N_val]
    scene_of: Tensor  # [N] scene id per sample
    cache_path: str
    grid: RasterGrid
    source: ScenarioSource  # the scenarios the samples come from (planning reloads whole scenes from it)


def sample_config(cfg: TrainConfig) -> SampleConfig:
    """The per-actor samples a run trains on: ``data.samples``, with the relaxations' distance fields where
    the objective uses them."""
    s = cfg.data.samples
    return replace(s, distance_fields=s.distance_fields or cfg.objective.prior == "relaxed")


def scenario_source(cfg: TrainConfig) -> ScenarioSource:
    """The run's scenarios: the configured source (a full AV2 download: only the configured splits)."""
    d = cfg.data
    splits = {"splits": tuple(d.splits)} if d.splits else {}
    return ScenarioSource(
        kind=d.source, root=d.root, num_scenarios=d.num_scenarios, seed=d.scenario_seed, sumo=d.sumo, **splits
    )


def build_data(cfg: TrainConfig, progress: bool = True, all_held_out: bool = False) -> RunData:
    """Build (or reuse) the sample cache of the configured source and split it by scenario; with
    ``all_held_out`` every sample is held out (data a run is scored on but never trained on), and the split
    options (``data.splits`` then only selects the splits read) are not applied.

    Batches are read through ``SampleDataset`` (``samples[index]``), which decodes what the cache stores
    compactly (an ``int8`` raster, for one); only the integer provenance is read column-wise, for the split.
    """
    d = cfg.data
    source = scenario_source(cfg)
    config = sample_config(cfg)
    info = build_cache(source, config, mode="train", cache_root=d.cache_root, workers=d.workers, progress=progress)
    dataset = SampleDataset(info.path)
    scenario = dataset.get(keys.SCENARIO_INDEX)
    if all_held_out:
        val_index = torch.arange(len(scenario))
        train_index = val_index[:0]
    else:
        items = info.manifest["items"]
        train_index, val_index, _ = split_samples(scenario, items, d.splits, d.val_fraction, d.split_seed)
    return RunData(
        samples=dataset,
        train_index=train_index,
        val_index=val_index,
        scene_of=scene_ids(scenario, dataset.get(keys.TIME_INDEX)),
        cache_path=str(info.path),
        grid=config.grid,
        source=source,
    )
