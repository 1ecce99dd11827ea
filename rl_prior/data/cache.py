"""The on-disk sample cache: built once per (source, config) into a tensordict memory-mapped directory.

``<cache_root>/<kind>-<key>/`` holds ``samples/`` (the memory-mapped TensorDict, batch ``[num_samples]``) and
``manifest.json`` (the key's inputs, the scenario ids by ``SCENARIO_INDEX``, the counts and the skipped
scenarios with their errors). The manifest is written last, so a folder with one is complete; ``build_cache``
returns at once when it exists. The key is a hash of the source description, the ``SampleConfig``, the mode,
the names of the prior/raster producers and ``CACHE_FORMAT``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path

import torch
from tensordict import TensorDict
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from rl_prior import keys
from rl_prior.data.samples import (
    PriorFactory,
    RasterFn,
    SampleConfig,
    SampleCounts,
    build_samples,
    dequantize_raster,
    map_input_raster,
    map_prior_factory,
)
from rl_prior.data.sources import ScenarioSource
from rl_prior.paths import REPO_ROOT

log = logging.getLogger(__name__)
CACHE_FORMAT = 2  # bump when the sample layout changes (2: the lane-following path)
MANIFEST = "manifest.json"


def default_cache_root() -> Path:
    """``$RL_PRIOR_CACHE`` when set, else ``.cache/samples`` in the repository (git-ignored)."""
    return Path(os.environ.get("RL_PRIOR_CACHE", REPO_ROOT / ".cache" / "samples"))


def _name(fn: object) -> str:
    return f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', type(fn).__qualname__)}"


def cache_spec(
    source: ScenarioSource,
    config: SampleConfig,
    mode: str,
    prior_factory: PriorFactory = map_prior_factory,
    raster_fn: RasterFn = map_input_raster,
) -> dict:
    """What the cache contents depend on: hashed into the key and recorded in the manifest."""
    return {
        "format": CACHE_FORMAT,
        "source": source.describe(),
        "config": config.to_dict(),
        "mode": mode,
        "prior_factory": _name(prior_factory),
        "raster_fn": _name(raster_fn),
    }


def cache_key(
    source: ScenarioSource,
    config: SampleConfig,
    mode: str,
    prior_factory: PriorFactory = map_prior_factory,
    raster_fn: RasterFn = map_input_raster,
) -> str:
    """Hex digest identifying the cache contents."""
    spec = cache_spec(source, config, mode, prior_factory, raster_fn)
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:20]


@dataclass
class CacheInfo:
    path: Path
    key: str
    num_samples: int
    built: bool  # False when an existing cache was reused
    manifest: dict


def _build_one(job: tuple) -> tuple[int, TensorDict | None, dict, str | None, str]:
    index, item, source, config, mode, prior_factory, raster_fn = job
    try:
        scenario = source.load(item)
        td, counts = build_samples(
            scenario,
            config,
            scenario_index=index,
            mode=mode,
            prior_factory=prior_factory,
            raster_fn=raster_fn,
        )
        return index, td, asdict(counts), None, scenario.scenario_id
    except ValueError as err:  # DataFormatError, MapFormatError, bad geometry: report and skip
        return index, None, asdict(SampleCounts()), f"{type(err).__name__}: {err}", ""


def build_cache(
    source: ScenarioSource,
    config: SampleConfig | None = None,
    *,
    mode: str = "train",
    cache_root: str | Path | None = None,
    workers: int = 1,
    progress: bool = True,
    prior_factory: PriorFactory = map_prior_factory,
    raster_fn: RasterFn = map_input_raster,
) -> CacheInfo:
    """Build the cache of ``source`` under ``cache_root`` (``default_cache_root()``), or reuse it.

    Scenarios are loaded and turned into samples in ``workers`` processes (the producers must be picklable:
    module-level functions); a scenario that fails is listed in the manifest with its error and skipped.
    """
    config = config or SampleConfig()
    key = cache_key(source, config, mode, prior_factory, raster_fn)
    path = Path(cache_root or default_cache_root()) / f"{source.kind}-{key}"
    manifest_path = path / MANIFEST
    if manifest_path.is_file():
        manifest = json.loads(manifest_path.read_text())
        return CacheInfo(path, key, manifest["num_samples"], False, manifest)
    if path.exists():  # an interrupted build
        shutil.rmtree(path)
    start = time.perf_counter()
    items = source.items()
    jobs = [(i, item, source, config, mode, prior_factory, raster_fn) for i, item in enumerate(items)]
    parts: dict[int, TensorDict] = {}
    totals = SampleCounts()
    failures: list[dict] = []
    scenario_ids = [""] * len(items)
    bar = tqdm(total=len(jobs), desc=f"samples {source.kind}", unit="scenario", disable=not progress)
    if workers > 1:
        pool = get_context("spawn").Pool(workers, initializer=torch.set_num_threads, initargs=(1,))
        results = pool.imap_unordered(_build_one, jobs)
    else:
        pool, results = None, map(_build_one, jobs)
    try:
        for index, td, counts, error, scenario_id in results:
            totals.add(SampleCounts(**counts))
            scenario_ids[index] = scenario_id
            if error is not None:
                failures.append({"item": str(items[index]), "error": error})
                log.warning("skipping scenario %s: %s", items[index], error)
            elif td is not None:
                parts[index] = td
            bar.update()
    finally:
        bar.close()
        if pool is not None:
            pool.close()
            pool.join()
    if not parts:
        raise ValueError(f"build_cache: no samples from {source.kind} ({len(items)} items, {len(failures)} failed)")
    # write the parts into one preallocated memory-mapped TensorDict (no in-memory concatenation)
    order = sorted(parts)
    total = sum(parts[i].batch_size[0] for i in order)
    path.mkdir(parents=True, exist_ok=True)
    samples = parts[order[0]][:1].expand(total).memmap_like(prefix=path / "samples")
    offset = 0
    for i in order:
        part = parts.pop(i)
        samples[offset : offset + part.batch_size[0]] = part
        offset += part.batch_size[0]
    manifest = {
        "key": key,
        **cache_spec(source, config, mode, prior_factory, raster_fn),
        "num_samples": samples.batch_size[0],
        "counts": asdict(totals),
        "failures": failures,
        "scenario_ids": scenario_ids,
        "items": [str(i) for i in items],
        "build_seconds": time.perf_counter() - start,
    }
    tmp = path / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1, default=str))
    tmp.rename(manifest_path)
    return CacheInfo(path, key, manifest["num_samples"], True, manifest)


class SampleDataset(Dataset):
    """Samples of a built cache, memory-mapped. ``dataset[i]`` is one sample; ``dataset[[i, j, ...]]`` (and
    ``__getitems__``, which ``DataLoader`` uses for a batch) one batched TensorDict by a single gather."""

    def __init__(self, cache_dir: str | Path) -> None:
        cache_dir = Path(cache_dir)
        if not (cache_dir / MANIFEST).is_file():
            raise FileNotFoundError(f"{cache_dir}: not a complete sample cache (no {MANIFEST})")
        self.path = cache_dir
        self.manifest = json.loads((cache_dir / MANIFEST).read_text())
        self.samples = TensorDict.load_memmap(cache_dir / "samples")

    def __len__(self) -> int:
        return self.samples.batch_size[0]

    def __getitem__(self, index):
        return self._decode(self.samples[index])

    def __getitems__(self, indices: list[int]) -> TensorDict:
        return self._decode(self.samples[torch.as_tensor(indices, dtype=torch.long)])

    @staticmethod
    def _decode(td: TensorDict) -> TensorDict:
        if td.get(keys.RASTER).dtype == torch.int8:  # stored quantised: one vectorised op per batch
            td = td.clone(recurse=False)
            td.set(keys.RASTER, dequantize_raster(td.get(keys.RASTER)))
        return td


def _batch_as_is(batch: TensorDict) -> TensorDict:
    return batch


def sample_loader(dataset: SampleDataset, batch_size: int, *, shuffle: bool = True, **kwargs) -> DataLoader:
    """A ``DataLoader`` yielding batched TensorDicts ``[batch_size]`` (one gather per batch, no collation)."""
    return DataLoader(dataset, batch_size=batch_size, shuffle=shuffle, collate_fn=_batch_as_is, **kwargs)
