"""``python -m rl_prior.data build-cache ...``: build (or find) the sample cache of a scenario source.

Its defaults are training's (those of ``ScenarioSource`` and ``SampleConfig``, which ``rl_prior.config.DataConfig``
takes its own from), and both go through ``build_cache`` and so ``cache_key``: a cache built here is the one
``rl-prior train`` reuses.

Examples::

    python -m rl_prior.data build-cache --source sumo --num-scenarios 1000 --workers 8
    python -m rl_prior.data build-cache --source av2_forecasting --root /data/av2 --split train
    python -m rl_prior.data build-cache --source av2_forecasting --split test --mode inference
    python -m rl_prior.data build-cache --source womd --root /data/womd/scenario --split train --split val
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from collections.abc import Sequence

from rl_prior.data.cache import build_cache, default_cache_root
from rl_prior.data.samples import SampleConfig
from rl_prior.data.sources import SOURCES, ScenarioSource


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m rl_prior.data", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build-cache", help="build the per-actor sample cache of a scenario source (or reuse it)")
    b.add_argument("--source", choices=SOURCES, default="sumo")
    b.add_argument(
        "--root",
        default=None,
        help="data root (AV2 default: $RL_PRIOR_DATA_ROOT or ../shared/data/av2; WOMD: $RL_PRIOR_WOMD_ROOT or "
        "../shared/data/womd)",
    )
    b.add_argument("--split", action="append", default=None, help="AV2 forecasting / WOMD split(s), repeatable")
    b.add_argument(
        "--num-scenarios",
        type=int,
        default=ScenarioSource.num_scenarios,
        help="simulator: scenarios (SUMO: 120 + 80 per two)",
    )
    b.add_argument("--seed", type=int, default=0, help="simulator: first scenario number")
    b.add_argument("--mode", choices=("train", "inference"), default="train")
    b.add_argument("--prediction-stride", type=float, default=SampleConfig.prediction_stride_s, help="seconds")
    b.add_argument("--history-steps", type=int, default=SampleConfig.history_steps)
    b.add_argument("--num-waypoints", type=int, default=SampleConfig.num_waypoints)
    b.add_argument(
        "--distance-fields", action="store_true", help="the relaxed priors' fields (objective.prior=relaxed)"
    )
    b.add_argument(
        "--raster-dtype",
        choices=("float16", "int8"),
        default=SampleConfig.raster_dtype,
        help="input-raster storage; int8 halves the cache (dequantised on read)",
    )
    b.add_argument("--cache-root", default=None, help=f"default: $RL_PRIOR_CACHE or {default_cache_root()}")
    b.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 1) - 1))
    b.add_argument("--no-progress", action="store_true")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    kwargs = {"splits": tuple(args.split)} if args.split else {}
    source = ScenarioSource(
        kind=args.source, root=args.root, num_scenarios=args.num_scenarios, seed=args.seed, **kwargs
    )
    config = SampleConfig(
        history_steps=args.history_steps,
        num_waypoints=args.num_waypoints,
        prediction_stride_s=args.prediction_stride,
        distance_fields=args.distance_fields,
        raster_dtype=args.raster_dtype,
    )
    info = build_cache(
        source,
        config,
        mode=args.mode,
        cache_root=args.cache_root,
        workers=args.workers,
        progress=not args.no_progress,
    )
    summary = {
        "cache": str(info.path),
        "built": info.built,
        "num_samples": info.num_samples,
        "counts": info.manifest["counts"],
        "failures": info.manifest["failures"],
    }
    print(json.dumps(summary, indent=1))
    return 0
