"""Cache identity, locking and size (issue rows 1, 9, 11, 19): the key follows the input files and nothing
else, a stale cache is named, two builders never destroy each other's work, a sample fits in 64 KB."""

from __future__ import annotations

import logging
import os
import shutil
import threading
from pathlib import Path

import pytest
import torch

from rl_prior import keys
from rl_prior.data import SampleConfig, SampleDataset, ScenarioSource, build_cache, build_samples, cache_key
from rl_prior.data.cache import MANIFEST
from rl_prior.locks import LockHeldError, file_lock

from .test_cache import SHORT_SIM
from .test_samples import PRODUCERS

VAL = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
TRAIN = "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca"


def _copy(av2_root: Path, dest: Path, sids=(VAL, TRAIN)) -> Path:
    for sid in sids:
        shutil.copytree(av2_root / "forecasting" / sid, dest / "forecasting" / sid)
    return dest


@pytest.mark.av2
def test_repaired_file_is_not_served_from_the_stale_cache(av2_root, tmp_path, caplog):
    """Row 1: truncate a parquet, build (skipped), restore it, build again: a new cache with both scenarios,
    and a warning naming the stale one."""
    data = _copy(av2_root, tmp_path / "av2")
    source = ScenarioSource("av2_forecasting", root=str(data))
    parquet = data / "forecasting" / TRAIN / f"scenario_{TRAIN}.parquet"
    intact = parquet.read_bytes()
    parquet.write_bytes(intact[: len(intact) // 2])
    broken = build_cache(source, cache_root=tmp_path / "cache", progress=False, **PRODUCERS)
    assert len(broken.manifest["failures"]) == 1
    parquet.write_bytes(intact)
    os.utime(parquet, ns=(parquet.stat().st_atime_ns, parquet.stat().st_mtime_ns + 10**9))  # a later write
    with caplog.at_level(logging.WARNING, logger="rl_prior.data.cache"):
        repaired = build_cache(source, cache_root=tmp_path / "cache", progress=False, **PRODUCERS)
    assert repaired.built and repaired.path != broken.path and repaired.manifest["failures"] == []
    assert repaired.manifest["replaces"] == [str(broken.path)]
    assert f"sample cache {broken.path} is stale" in caplog.text and TRAIN in caplog.text
    assert len(torch.unique(SampleDataset(repaired.path).samples.get(keys.SCENARIO_INDEX))) == 2


@pytest.mark.av2
def test_key_ignores_simulator_knobs_for_files_and_follows_their_content(av2_root, tmp_path):
    """Row 11 (the key part): ``num_scenarios`` / ``seed`` do not change an AV2 key; a file's size does."""
    data = _copy(av2_root, tmp_path / "av2", sids=(VAL,))
    config = SampleConfig()
    a = cache_key(ScenarioSource("av2_forecasting", root=str(data), num_scenarios=100), config, "train")
    b = cache_key(ScenarioSource("av2_forecasting", root=str(data), num_scenarios=48, seed=3), config, "train")
    assert a == b
    archive = data / "forecasting" / VAL / f"log_map_archive_{VAL}.json"
    archive.write_text(archive.read_text() + " ")
    c = cache_key(ScenarioSource("av2_forecasting", root=str(data)), config, "train")
    assert c.split("-")[0] == a.split("-")[0] and c != a  # same spec, other inputs
    sim = SampleConfig(), "train"
    assert cache_key(ScenarioSource(num_scenarios=4), *sim) != cache_key(ScenarioSource(num_scenarios=5), *sim)


@pytest.mark.av2
def test_build_cache_cli_and_training_share_the_cache(av2_root, tmp_path):
    """Row 11: ``build-cache`` with its defaults, then training's data step on the same source: reused."""
    from rl_prior.config import TrainConfig
    from rl_prior.data.cli import main
    from rl_prior.training.build import build_data

    data = _copy(av2_root, tmp_path / "av2", sids=(VAL,))
    cache = tmp_path / "cache"
    main(["build-cache", "--source", "av2_forecasting", "--root", str(data), "--cache-root", str(cache),
          "--workers", "1", "--no-progress"])  # fmt: skip
    built = [p for p in cache.iterdir() if p.is_dir()]
    assert len(built) == 1 and (built[0] / MANIFEST).is_file()
    cfg = TrainConfig()
    cfg.data.source, cfg.data.root, cfg.data.cache_root, cfg.data.workers = "av2_forecasting", str(data), str(cache), 1
    run = build_data(cfg, progress=False)
    assert Path(run.cache_path) == built[0] and [p for p in cache.iterdir() if p.is_dir()] == built


def test_second_builder_waits_and_reuses_never_deleting_the_first(tmp_path):
    """Row 9: while one builder holds the lock, a second one with a timeout fails naming the holder and
    leaves the half-written folder alone; two builders at once end with one build and one reuse."""
    source = ScenarioSource("sumo", num_scenarios=1, seed=2, sumo=SHORT_SIM)
    key = cache_key(source, SampleConfig(), "train", **PRODUCERS)
    path = tmp_path / f"sumo-{key}"
    (path / "samples").mkdir(parents=True)  # the first builder's half-written output
    with file_lock(tmp_path / f"sumo-{key}.lock", "test holder"):
        with pytest.raises(LockHeldError, match=rf"sample cache {path} is still in use by pid {os.getpid()}"):
            build_cache(source, cache_root=tmp_path, progress=False, lock_timeout_s=0.3, **PRODUCERS)
        assert (path / "samples").is_dir()
    shutil.rmtree(path)

    results = []

    def build():
        results.append(build_cache(source, cache_root=tmp_path, progress=False, **PRODUCERS))

    threads = [threading.Thread(target=build) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(r.built for r in results) == [False, True] and results[0].path == results[1].path
    assert len(SampleDataset(results[0].path)) == results[0].num_samples > 0


@pytest.mark.av2
def test_a_real_sample_takes_at_most_64_kb_and_decodes_exactly(av2_root, tmp_path):
    """Row 19: the real map priors and raster of an AV2 scenario, default grid: <= 64 KB per sample on disk
    (measured ~8 KB; the dense arrays are ~518 KB), decoded bit-for-bit equal to what the builder made."""
    data = _copy(av2_root, tmp_path / "av2", sids=(VAL,))
    source = ScenarioSource("av2_forecasting", root=str(data))
    config = SampleConfig(prediction_stride_s=2.0)
    info = build_cache(source, config, cache_root=tmp_path / "cache", progress=False)
    disk = sum(f.stat().st_size for f in info.path.rglob("*") if f.is_file())
    assert disk / info.num_samples <= 64 * 1024
    direct, _ = build_samples(source.load(source.items()[0]), config)
    stored = SampleDataset(info.path)[list(range(info.num_samples))]
    assert set(stored.keys(True, True)) == set(direct.keys(True, True))
    for k in direct.keys(True, True):
        assert stored.get(k).dtype == direct.get(k).dtype and torch.equal(stored.get(k), direct.get(k)), k


@pytest.mark.av2
def test_no_samples_names_the_root_and_the_expected_layout(av2_root, tmp_path):
    """Row 13: an extra folder level gave "0 items, 0 failed" without naming the root or the layout."""
    nested = tmp_path / "av2"
    shutil.copytree(av2_root / "forecasting" / VAL, nested / "extra" / VAL)
    source = ScenarioSource("av2_forecasting", root=str(nested))
    with pytest.raises(ValueError, match=rf"no samples from av2_forecasting at {nested} \(1 items, 1 failed.*"
                       r"an extra folder level\?\); expected layout <root>/<scenario id>/"):  # fmt: skip
        build_cache(source, cache_root=tmp_path / "cache", progress=False, **PRODUCERS)
