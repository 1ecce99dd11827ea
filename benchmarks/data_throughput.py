"""Scenario -> sample throughput, single process (one core), printed as a table.

AV2 forecasting: scenarios/s and samples/s per core with the time split into parsing (tracks + map),
map priors (traffic rules, reachable lanes, SDV route, masks), rasterisation (input raster) and the rest
(features, TensorDict assembly); the hours to preprocess the full AV2 training split (199,908 scenarios)
on 16 cores are extrapolated from the per-core rate. Simulator: scenarios/s per core by layout, and
samples/s with the same sample builder. Every rate is also given as a ratio to the issue's target of
10 scenarios/s/core.

    PYTHONPATH=. python benchmarks/data_throughput.py [--repeats 3] [--sim-scenarios 4]
    PYTHONPATH=. python benchmarks/data_throughput.py --storage   # cache bytes per sample, decoding rate
"""

from __future__ import annotations

import argparse
import time

import torch

from rl_prior.data import SampleConfig, SimConfig, build_samples, find_av2_forecasting, load_av2_forecasting
from rl_prior.data.samples import map_input_raster, map_prior_factory
from rl_prior.data.sim.generate import simulate
from rl_prior.paths import av2_root

AV2_TRAIN_SCENARIOS = 199_908
TARGET = 10.0  # scenarios / s / core


class Timed:
    """Wraps the injected producers to accumulate their time."""

    def __init__(self) -> None:
        self.priors = 0.0
        self.raster = 0.0

    def prior_factory(self, *args, **kwargs):
        t = time.perf_counter()
        masks_of = map_prior_factory(*args, **kwargs)
        self.priors += time.perf_counter() - t

        def timed(actor):
            t = time.perf_counter()
            out = masks_of(actor)
            self.priors += time.perf_counter() - t
            return out

        return timed

    def raster_fn(self, *args):
        t = time.perf_counter()
        out = map_input_raster(*args)
        self.raster += time.perf_counter() - t
        return out


def bench_av2(repeats: int, config: SampleConfig, times: str) -> list[tuple]:
    dirs = find_av2_forecasting(av2_root())
    timer = Timed()
    parse = total = 0.0
    n_scen = n_samples = 0
    for _ in range(repeats):
        for d in dirs:
            t0 = time.perf_counter()
            s = load_av2_forecasting(d)
            t1 = time.perf_counter()
            mode = "train" if s.has_future else "inference"
            td, counts = build_samples(
                s, config, mode=mode, prior_factory=timer.prior_factory, raster_fn=timer.raster_fn
            )
            t2 = time.perf_counter()
            parse += t1 - t0
            total += t2 - t0
            n_scen += 1
            n_samples += counts.samples
    rate = n_scen / total
    rest = total - parse - timer.priors - timer.raster
    hours = AV2_TRAIN_SCENARIOS / (rate * 16) / 3600
    return [
        (
            f"av2_forecasting, {times}",
            f"{len(dirs)} x {repeats}",
            f"{rate:.2f}",
            f"{n_samples / total:.1f}",
            f"{rate / TARGET:.2f}",
            f"{parse / total:.0%}",
            f"{timer.priors / total:.0%}",
            f"{timer.raster / total:.0%}",
            f"{rest / total:.0%}",
            f"{hours:.1f}",
        ),
    ]


def bench_sim(n: int, config: SampleConfig) -> list[tuple]:
    rows = []
    for layout in ("four_way_intersection", "multi_lane_road"):
        sim = SimConfig(layouts=(layout,))
        t_sim = t_samples = 0.0
        n_samples = 0
        timer = Timed()
        for seed in range(n):
            t0 = time.perf_counter()
            s = simulate(seed, sim)
            t1 = time.perf_counter()
            _, counts = build_samples(s, config, prior_factory=timer.prior_factory, raster_fn=timer.raster_fn)
            t_samples += time.perf_counter() - t1
            t_sim += t1 - t0
            n_samples += counts.samples
        total = t_sim + t_samples
        rest = t_samples - timer.priors - timer.raster
        rows.append(
            (
                f"sim {layout}, every 1 s",
                f"{n}",
                f"{n / total:.2f} ({n / t_sim:.2f} sim only)",
                f"{n_samples / total:.1f}",
                f"{n / total / TARGET:.2f}",
                f"{t_sim / total:.0%} (sim)",
                f"{timer.priors / total:.0%}",
                f"{timer.raster / total:.0%}",
                f"{rest / total:.0%}",
                "",
            )
        )
    return rows


# --- cache storage: bytes per sample and decoding rate (issue 10) ---------------------------------------


def _dense_bytes(td) -> int:
    return sum(v.numel() * v.element_size() for v in td.values(include_nested=True, leaves_only=True))


def bench_storage(batch: int = 64, repeats: int = 5) -> None:
    """The compact cache (``rl_prior.data.storage``) of the AV2 samples with the default ``SampleConfig``:
    bytes per sample on disk against the dense arrays it decodes to, the full-training-split estimate, and
    batches/s of decoding against gathering the same batch from a dense in-memory TensorDict."""
    import tempfile
    from pathlib import Path

    from rl_prior.data import ScenarioSource, build_cache
    from rl_prior.data.cache import SampleDataset

    with tempfile.TemporaryDirectory() as tmp:
        for dtype in ("float16", "int8"):
            info = build_cache(
                ScenarioSource("av2_forecasting"), SampleConfig(raster_dtype=dtype), cache_root=tmp, progress=False
            )
            ds = SampleDataset(info.path)
            n = len(ds)
            disk = sum(f.stat().st_size for f in Path(info.path).rglob("*") if f.is_file())
            dense = ds[:]
            per_dense = _dense_bytes(dense) / n
            per_disk = disk / n
            per_scenario = n / info.manifest["counts"]["scenarios"]
            full_gb = per_disk * per_scenario * AV2_TRAIN_SCENARIOS / 1e9
            idx = torch.randperm(n, generator=torch.Generator().manual_seed(0))[:batch]
            t = time.perf_counter()
            for _ in range(repeats):
                ds.samples[idx]
            t_decode = (time.perf_counter() - t) / repeats
            t = time.perf_counter()
            for _ in range(repeats):
                dense[idx]
            t_dense = (time.perf_counter() - t) / repeats
            print(
                f"raster {dtype}: {n} samples, {per_disk / 1e3:.1f} KB/sample on disk vs {per_dense / 1e3:.0f} KB "
                f"dense ({per_dense / per_disk:.0f}x smaller, {per_disk / 65536:.2f} of the 64 KB target); "
                f"{per_scenario:.1f} samples/scenario -> full AV2 train split ({AV2_TRAIN_SCENARIOS:,} scenarios) "
                f"{full_gb:.0f} GB; batch of {batch}: decode {t_decode * 1e3:.1f} ms "
                f"({batch / t_decode:.0f} samples/s/core), dense gather {t_dense * 1e3:.1f} ms "
                f"(decode / gather {t_decode / t_dense:.1f}x)"
            )


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--sim-scenarios", type=int, default=4)
    p.add_argument("--storage", action="store_true", help="only the cache-storage section")
    args = p.parse_args()
    torch.set_num_threads(1)  # per-core figures
    if args.storage:
        bench_storage()
        return
    config = SampleConfig()
    # warm-up: imports, torch and OpenCV first calls
    build_samples(load_av2_forecasting(find_av2_forecasting(av2_root())[0]), config)
    rows = bench_av2(args.repeats, config, "every 1 s")
    rows += bench_av2(args.repeats, SampleConfig(prediction_stride_s=100.0), "AV2 step 49 only")
    rows += bench_sim(args.sim_scenarios, config)
    head = (
        "source",
        "scenarios",
        "scen/s/core",
        "samples/s/core",
        "x target",
        "parse",
        "priors",
        "raster",
        "rest",
        "h AV2 train @16",
    )
    widths = [max(len(str(r[i])) for r in [head, *rows]) for i in range(len(head))]
    for r in [head, *rows]:
        print(" | ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)))


if __name__ == "__main__":
    main()
