"""The on-disk sample cache: built once per (source, config) into a tensordict memory-mapped directory, and
named by its key; it is read by ``rl_prior.data.dataset`` (``SampleDataset``, ``sample_loader``).

``<cache_root>/<kind>-<key>/`` holds the samples in the compact form of ``rl_prior.data.storage`` and
``manifest.json`` (the key's inputs, the scenario ids by ``SCENARIO_INDEX``, the counts and the skipped
scenarios with their errors). The manifest is written last, so a folder with one is complete; ``build_cache``
returns at once when it exists. The key (``cache_key``) hashes what determines the contents: the source
description without knobs that do not matter for it, the ``SampleConfig``, the mode, the names of the
prior/raster producers, ``CACHE_FORMAT``, and for file sources the sizes and modification times of every
input file, so a repaired or replaced file makes a new cache (the stale one is named in a warning).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from tensordict import TensorDict
from tqdm import tqdm

from rl_prior.data import av2_forecasting, av2_sensor
from rl_prior.data.producers import PriorFactory, RasterFn, map_input_raster, map_prior_factory
from rl_prior.data.samples import build_samples
from rl_prior.data.schema import SampleConfig, SampleCounts
from rl_prior.data.sources import ScenarioSource
from rl_prior.data.storage import encode, storage_layout, write_blobs
from rl_prior.data.womd import reader as womd_reader
from rl_prior.data.workers import WorkerDeath, crash_safe_map
from rl_prior.locks import file_lock
from rl_prior.paths import cache_home

log = logging.getLogger(__name__)
# bump when the stored sample layout, or what the default producers store from the same input, changes (2: compact
# storage; 3: the lane-following path; 4: the SDV route keeps the SDV's own lane)
CACHE_FORMAT = 4
MANIFEST = "manifest.json"
# Sources whose items are files: their content identity is the files' sizes and modification times, and the
# simulator's knobs (``num_scenarios``, ``seed``) do not change what they hold.
INPUT_FILES: dict[str, Callable[[str], list[Path]]] = {
    "av2_forecasting": av2_forecasting.input_files,
    "av2_sensor": av2_sensor.input_files,
    "womd": womd_reader.input_files,
}
SIMULATOR_KNOBS = ("num_scenarios", "seed")


def default_cache_root() -> Path:
    """``$RL_PRIOR_CACHE`` when set, else ``samples`` under ``paths.cache_home()`` (git-ignored ``.cache/`` in a
    checkout)."""
    return Path(os.environ.get("RL_PRIOR_CACHE", cache_home() / "samples"))


KEY_NAMES: dict[Callable, str] = {
    map_prior_factory: "rl_prior.data.samples.map_prior_factory",
    map_input_raster: "rl_prior.data.samples.map_input_raster",
}
"""The default producers under the names the cache key has always given them: they lived in
``rl_prior.data.samples`` until it was split (``rl_prior.data.producers`` now), and moving code must not
change the key of every cache built."""


def _name(fn: object) -> str:
    if fn in KEY_NAMES:
        return KEY_NAMES[fn]
    return f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', type(fn).__qualname__)}"


def _digest(obj: object, n: int) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:n]


READER_VERSIONS: dict[str, int] = {"av2_sensor": 2}
"""A file source's reader version where it changed what it reads from the same files (bump on such a change;
in the key, so caches of the old reading are rebuilt). av2_sensor 2: causal velocities (backward differences)."""


def source_identity(source: ScenarioSource) -> dict:
    """``source.describe()`` without the knobs that do not determine a file source's scenarios, with the
    reader's version where it has one (``READER_VERSIONS``)."""
    d = source.describe()
    if source.kind in INPUT_FILES:
        for knob in SIMULATOR_KNOBS:
            d.pop(knob, None)
    if source.kind in READER_VERSIONS:
        d["reader_version"] = READER_VERSIONS[source.kind]
    return d


def input_fingerprints(source: ScenarioSource, items: list) -> list[str]:
    """Per item, a digest of the names, sizes and modification times (ns) of the files its reader reads;
    empty for a generated source (its description identifies it)."""
    files_of = INPUT_FILES.get(source.kind)
    if files_of is None:
        return []
    out = []
    for item in items:
        stats = [(f.name, f.stat().st_size, f.stat().st_mtime_ns) for f in files_of(str(item))]
        out.append(_digest(stats, 16))
    return out


def cache_spec(
    source: ScenarioSource,
    config: SampleConfig,
    mode: str,
    prior_factory: PriorFactory = map_prior_factory,
    raster_fn: RasterFn = map_input_raster,
) -> dict:
    """What the cache contents depend on besides the input files: hashed into the key, kept in the manifest."""
    return {
        "format": CACHE_FORMAT,
        "source": source_identity(source),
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
    items: list | None = None,
) -> str:
    """``<spec digest>-<inputs digest>``: the one key of a cache, used by ``build_cache`` (so by both
    ``build-cache`` and training). A changed input file changes the second part only, which is how a stale
    cache of the same spec is recognised."""
    items = source.items() if items is None else items
    spec = _digest(cache_spec(source, config, mode, prior_factory, raster_fn), 12)
    return f"{spec}-{_digest(input_fingerprints(source, items), 8)}"


@dataclass
class CacheInfo:
    path: Path
    key: str
    num_samples: int
    built: bool  # False when an existing cache was reused
    manifest: dict


def _build_one(job: tuple) -> tuple[int, TensorDict | None, list[bytes], dict, str | None, str, dict | None]:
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
        dense, blobs = encode(td) if td is not None else (None, [])
        layout = storage_layout(td) if td is not None else None
        return index, dense, blobs, asdict(counts), None, scenario.scenario_id, layout
    except ValueError as err:  # DataFormatError, MapFormatError, bad geometry: report and skip
        return index, None, [], asdict(SampleCounts()), f"{type(err).__name__}: {err}", "", None


def _report_stale(path: Path, items: list, inputs: list[str]) -> list[str]:
    """Caches of the same spec built from other input files: logged with the items that changed."""
    spec = path.name.rsplit("-", 1)[0]
    stale = []
    for other in sorted(path.parent.glob(f"{spec}-*")):
        if other == path or not (other / MANIFEST).is_file():
            continue
        old = json.loads((other / MANIFEST).read_text())
        before = dict(zip(old.get("items", []), old.get("inputs", []), strict=False))
        now = dict(zip(map(str, items), inputs, strict=True))
        changed = sorted(k for k in now.keys() | before.keys() if now.get(k) != before.get(k))
        log.warning(
            "sample cache %s is stale: %d input item(s) changed, added or removed since it was built (first: %s); "
            "building %s (delete the stale one to free its space)",
            other,
            len(changed),
            changed[:3],
            path,
        )
        stale.append(str(other))
    return stale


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
    lock_timeout_s: float | None = None,
) -> CacheInfo:
    """Build the cache of ``source`` under ``cache_root`` (``default_cache_root()``), or reuse it.

    Scenarios are loaded and turned into samples in ``workers`` processes (the producers must be picklable:
    module-level functions; one worker: in this process); a scenario that fails is listed in the manifest
    with its error and skipped, and so is one whose worker process dies (``crash_safe_map``: a C++ abort, a
    segfault, the out-of-memory killer; its error names the signal), without losing the others' samples.
    The build holds an advisory lock (``<cache>.lock``): a second builder of the same key waits for it
    (``lock_timeout_s``: at most that long) and then reuses its result; only the lock holder ever removes a
    half-written folder (left by a killed build).
    """
    config = config or SampleConfig()
    items = source.items()
    key = cache_key(source, config, mode, prior_factory, raster_fn, items)
    path = Path(cache_root or default_cache_root()) / f"{source.kind}-{key}"
    manifest_path = path / MANIFEST
    if manifest_path.is_file():
        manifest = json.loads(manifest_path.read_text())
        return CacheInfo(path, key, manifest["num_samples"], False, manifest)
    with file_lock(path.parent / (path.name + ".lock"), f"sample cache {path}", timeout_s=lock_timeout_s):
        if manifest_path.is_file():  # another process built it while we waited
            manifest = json.loads(manifest_path.read_text())
            return CacheInfo(path, key, manifest["num_samples"], False, manifest)
        if path.exists():  # left by a killed build (we hold the lock: nobody is writing it)
            log.warning("removing the incomplete sample cache %s (a build was interrupted)", path)
            shutil.rmtree(path)
        inputs = input_fingerprints(source, items)
        stale = _report_stale(path, items, inputs)
        manifest = _build(source, config, mode, prior_factory, raster_fn, items, path, workers, progress)
        manifest.update({"key": key, "inputs": inputs, "replaces": stale})
        tmp = path / (MANIFEST + ".tmp")
        tmp.write_text(json.dumps(manifest, indent=1, default=str))
        tmp.rename(manifest_path)
    return CacheInfo(path, key, manifest["num_samples"], True, manifest)


def _build(
    source: ScenarioSource,
    config: SampleConfig,
    mode: str,
    prior_factory: PriorFactory,
    raster_fn: RasterFn,
    items: list[str | int],
    path: Path,
    workers: int,
    progress: bool,
) -> dict:
    """Samples of every item into ``path``: the dense part memory-mapped, the map planes as blobs."""
    start = time.perf_counter()
    jobs = [(i, item, source, config, mode, prior_factory, raster_fn) for i, item in enumerate(items)]
    parts: dict[int, tuple[TensorDict, list[bytes]]] = {}
    totals = SampleCounts()
    failures: list[dict] = []
    scenario_ids = [""] * len(items)
    layout = None
    bar = tqdm(total=len(jobs), desc=f"samples {source.kind}", unit="scenario", disable=not progress)
    # one worker: in this process (a reader that crashes it ends the build); more: crash-safe processes
    results = (
        zip(jobs, map(_build_one, jobs), strict=True) if workers <= 1 else crash_safe_map(_build_one, jobs, workers)
    )
    try:
        for job, result in results:
            if isinstance(result, WorkerDeath):  # a counted skip, like a file that fails to load
                result = (job[0], None, [], asdict(SampleCounts()), f"WorkerDeath: {result}", "", None)
            index, dense, blobs, counts, error, scenario_id, part_layout = result
            totals.add(SampleCounts(**counts))
            scenario_ids[index] = scenario_id
            if error is not None:
                failures.append({"item": str(items[index]), "error": error})
                log.warning("skipping scenario %s: %s", items[index], error)
            elif dense is not None:
                parts[index] = (dense, blobs)
                layout = layout or part_layout
            bar.update()
    finally:
        bar.close()
        if hasattr(results, "close"):  # the crash-safe map: shut its pool down now, not when collected
            results.close()
    if not parts:
        where = source_identity(source).get("root", source.kind)
        first = "; ".join(f"{f['item']}: {f['error']}" for f in failures[:2])
        raise ValueError(
            f"build_cache: no samples from {source.kind} at {where} ({len(items)} items, {len(failures)} failed, "
            f"{totals.skipped_no_future} without a future, {totals.scenarios_without_samples} without an "
            f"eligible actor){'; first failures: ' + first if first else ''}"
        )
    if failures:
        log.warning(
            "%d of %d items skipped, each listed with its error in %s", len(failures), len(items), path / MANIFEST
        )
    # write the parts into one preallocated memory-mapped TensorDict (no in-memory concatenation)
    order = sorted(parts)
    total = sum(parts[i][0].batch_size[0] for i in order)
    path.mkdir(parents=True, exist_ok=True)
    samples = parts[order[0]][0][:1].expand(total).memmap_like(prefix=path / "samples")
    write_blobs(path, [parts[i][1] for i in order])
    offset = 0
    for i in order:
        part = parts.pop(i)[0]
        samples[offset : offset + part.batch_size[0]] = part
        offset += part.batch_size[0]
    return {
        **cache_spec(source, config, mode, prior_factory, raster_fn),
        "storage": layout,
        "num_samples": samples.batch_size[0],
        "counts": asdict(totals),
        "failures": failures,
        "scenario_ids": scenario_ids,
        "items": [str(i) for i in items],
        "build_seconds": time.perf_counter() - start,
    }


__all__ = [
    "CACHE_FORMAT",
    "MANIFEST",
    "CacheInfo",
    "WorkerDeath",
    "build_cache",
    "cache_key",
    "cache_spec",
    "crash_safe_map",
    "default_cache_root",
    "input_fingerprints",
    "source_identity",
]
