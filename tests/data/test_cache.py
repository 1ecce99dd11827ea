"""The sample cache: built once, reused, keyed by the config; bad scenarios listed and skipped; the loader."""

from __future__ import annotations

import shutil
import time
from dataclasses import replace

import numpy as np
import pytest
import torch

from rl_prior import keys
from rl_prior.data import (
    SampleConfig,
    SampleDataset,
    ScenarioSource,
    build_cache,
    build_samples,
    sample_loader,
)
from rl_prior.data.sumo import SumoConfig

from .test_samples import PRODUCERS

# one scenario per (short) SUMO simulation
SHORT_SIM = SumoConfig(layouts=("grid3x2",), warmup_s=30.0, scenarios_per_simulation=1, sdvs_per_window=1)


def test_cache_is_built_once_and_reused(tmp_path):
    source = ScenarioSource("sumo", num_scenarios=1, seed=1, sumo=SHORT_SIM)
    first = build_cache(source, cache_root=tmp_path, progress=False, **PRODUCERS)
    assert first.built and first.num_samples > 0
    assert first.manifest["counts"]["scenarios"] == 1 and first.manifest["failures"] == []
    assert first.manifest["scenario_ids"] == ["grid3x2-1-0-0"]
    files = {p: p.stat().st_mtime_ns for p in first.path.rglob("*") if p.is_file()}
    start = time.perf_counter()
    second = build_cache(source, cache_root=tmp_path, progress=False, **PRODUCERS)
    assert not second.built and second.path == first.path and second.num_samples == first.num_samples
    assert {p: p.stat().st_mtime_ns for p in first.path.rglob("*") if p.is_file()} == files  # nothing rewritten
    assert time.perf_counter() - start < 1.0
    # another config is another cache
    other = build_cache(source, SampleConfig(max_neighbours=4), cache_root=tmp_path, progress=False, **PRODUCERS)
    assert other.built and other.key != first.key and other.path != first.path
    assert SampleDataset(other.path).samples[keys.NEIGHBOURS].shape[1] == 4


def test_dataset_and_loader_read_the_cache(tmp_path):
    source = ScenarioSource("sumo", num_scenarios=1, sumo=SHORT_SIM)
    info = build_cache(source, cache_root=tmp_path, progress=False, **PRODUCERS)
    ds = SampleDataset(info.path)
    assert len(ds) == info.num_samples
    direct, _ = build_samples(source.load(source.items()[0]), **PRODUCERS)
    assert (ds.samples[:] == direct).all()  # the compact stored copy decodes to exactly what the builder made
    one = ds[3]
    assert one[keys.FUTURE].shape == (11, 2) and one[keys.HISTORY].shape == (11, 8)
    batch = next(iter(sample_loader(ds, batch_size=8, shuffle=True, generator=torch.Generator().manual_seed(0))))
    assert batch.batch_size == torch.Size([8]) and batch[keys.REACHABLE_MASK].shape == (8, 200, 160)
    idx = batch[keys.TRACK_INDEX], batch[keys.TIME_INDEX]
    match = [
        (ds.samples[keys.TRACK_INDEX] == i) & (ds.samples[keys.TIME_INDEX] == t) for i, t in zip(*idx, strict=True)
    ]
    assert all(int(m.sum()) == 1 for m in match)
    with pytest.raises(FileNotFoundError, match="not a complete sample cache"):
        SampleDataset(tmp_path)


@pytest.mark.av2
def test_bad_scenario_is_listed_and_skipped(av2_root, tmp_path):
    data = tmp_path / "av2"
    for sid in ("0a1e6f0a-1817-4a98-b02e-db8c9327d151", "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca"):
        shutil.copytree(av2_root / "forecasting" / sid, data / "forecasting" / sid)
    bad = data / "forecasting" / "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca"
    (bad / "scenario_0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca.parquet").write_bytes(b"PAR1 truncated")
    info = build_cache(
        ScenarioSource("av2_forecasting", root=str(data)),
        cache_root=tmp_path / "cache",
        progress=False,
        **PRODUCERS,
    )
    failures = info.manifest["failures"]
    assert len(failures) == 1 and "scenario_0a0a2bb7" in failures[0]["error"] and "truncated" in failures[0]["error"]
    ds = SampleDataset(info.path)
    assert set(np.unique(ds.samples[keys.SCENARIO_INDEX].numpy())) == {1}  # the good one (index 1 sorted)


@pytest.mark.av2
def test_int8_raster_cache_reads_back_as_float16(tmp_path):
    """``raster_dtype="int8"`` halves the raster on disk; the dataset returns it within 1/254 of float16."""
    source = ScenarioSource("av2_forecasting")
    config = SampleConfig(prediction_stride_s=100.0)
    full = SampleDataset(build_cache(source, config, cache_root=tmp_path, progress=False).path)
    small_info = build_cache(source, replace(config, raster_dtype="int8"), cache_root=tmp_path, progress=False)
    small = SampleDataset(small_info.path)
    assert small.manifest["storage"]["raster_dtype"] == "int8"
    a, b = full[list(range(len(full)))], small[list(range(len(small)))]
    assert b[keys.RASTER].dtype == torch.float16
    assert (a[keys.RASTER].float() - b[keys.RASTER].float()).abs().max() <= 1 / 254 + 1e-3
    assert torch.equal(a[keys.REACHABLE_MASK], b[keys.REACHABLE_MASK])


# --- a reader crash is a skip, not a hang (issue 20 row 4) ------------------------------------------------


@pytest.mark.slow  # spawns about ten processes
def test_crash_safe_map_names_the_dead_workers_and_keeps_the_rest():
    """Two of eight jobs kill their worker (SIGKILL, as the OOM killer; abort, as pyarrow's C++ error): each is
    identified alone and yielded as a ``WorkerDeath`` naming the signal; every other result comes back once."""
    from rl_prior.data.cache import WorkerDeath, crash_safe_map

    from .worker_faults import DIES_BY_ABORT, DIES_BY_SIGKILL, deadline, square_or_die

    with deadline(240):
        out = list(crash_safe_map(square_or_die, list(range(8)), workers=2))
    assert sorted(job for job, _ in out) == list(range(8))  # each job once: no loss, no duplicate
    results = dict(out)
    assert {j: r for j, r in results.items() if not isinstance(r, WorkerDeath)} == {
        j: j * j for j in range(8) if j not in (DIES_BY_SIGKILL, DIES_BY_ABORT)
    }
    assert results[DIES_BY_SIGKILL] == "worker died: signal 9 (SIGKILL) (the out-of-memory killer sends it)"
    assert results[DIES_BY_ABORT] == "worker died: signal 6 (SIGABRT)"


@pytest.mark.slow
@pytest.mark.av2
def test_build_with_a_dying_worker_counts_the_scenario_and_finishes(av2_root, tmp_path):
    """On main the pool never got the task back and the build hung forever; now the scenario whose worker
    died is a counted failure in the manifest and the others are built."""
    from .test_samples import empty_raster
    from .worker_faults import deadline, priors_or_die

    root = tmp_path / "av2"
    for sid in ("0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca", "0a1e6f0a-1817-4a98-b02e-db8c9327d151"):
        (root / sid).parent.mkdir(parents=True, exist_ok=True)
        (root / sid).symlink_to(av2_root / "forecasting" / sid, target_is_directory=True)
    source = ScenarioSource("av2_forecasting", root=str(root))
    with deadline(300):
        info = build_cache(
            source,
            cache_root=tmp_path / "c",
            workers=2,
            progress=False,
            prior_factory=priors_or_die,
            raster_fn=empty_raster,
        )
    train = str(root / "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca")
    assert info.built and info.num_samples > 0
    assert info.manifest["failures"] == [
        {"item": train, "error": "WorkerDeath: worker died: signal 9 (SIGKILL) (the out-of-memory killer sends it)"}
    ]
    assert info.manifest["scenario_ids"] == ["", "0a1e6f0a-1817-4a98-b02e-db8c9327d151"]
