"""How long the SUMO layouts' blocks should be and how often vehicles turn: a grid search against real scenes.

    RL_PRIOR_DATA_ROOT=/work/shared/data/av2 python benchmarks/calibrate_blocks.py --scales 1 1.5 2 3 \
        --turns 0.15 0.25 0.35 0.45

Each candidate is the default source (the calibrated drivers, signal timing and demand) with every layout's
blocks scaled by ``s`` (``rl_prior.data.sumo.networks.layout``: ``"grid3x2*s"``, junctions and arms ``s``
times as far apart) and a turn share of ``p`` left and ``p`` right at every junction (``--turns``; the
default source's is 0.45), simulated on ``--seeds`` (one simulation per seed, ``--windows`` windows each).
Its traffic statistics (``rl_prior.data.traffic_stats``) are compared with the real scenes of each of
``REAL_SOURCES``. Per candidate: the W1 of the junction distance, the fast vehicles' speed change, the
speed, the speed change over 5 s and the turn shares, and the mean normalised W1 over the calibration's
features plus those two new ones. ``calibrate_sumo.py`` fits the drivers; this script fits what drivers
cannot change. Per source: the fast vehicles' (``FAST``, at >= 9 m/s) mean signed speed
change over 5 s, their share and count, and the junction distance's median and 90th percentile.

The pick is the candidate of the smallest mean normalised W1 to the fit source (``--fit``); the others are
held out. A junction's turn probability is not the share of actor-samples labelled turning (only those
within 5 s of a junction can be), which is why it is searched rather than read off the real scenes.

Why: a forecaster trained on the layouts expects a fast vehicle to brake for a junction within its 5 s
horizon, because on 120-150 m blocks with 90 % of vehicles turning it almost always does; on the real scenes
a fast vehicle mostly keeps its speed (BENCHMARKS.md, the real-data table).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))  # the sibling script (torchrl installs a package "benchmarks")
from calibrate_sumo import REAL_SOURCES, real_scenes, sumo_features  # noqa: E402

from rl_prior.data.sumo import SumoConfig  # noqa: E402
from rl_prior.data.sumo.calibration import CALIBRATION_FEATURES  # noqa: E402
from rl_prior.data.traffic_stats import (  # noqa: E402
    PREDICTED,
    TrafficFeatures,
    TrafficStatsConfig,
    distances,
    mean_normalised_w1,
    traffic_features,
)

FAST = TrafficStatsConfig().banded_speed_changes()[-1]
"""The signed speed change over 5 s of the fast moving vehicles (at >= 9 m/s)."""
FEATURES = (*CALIBRATION_FEATURES, "junction_distance", FAST)


def scaled(cfg: SumoConfig, scale: float, turns: float | None = None) -> SumoConfig:
    """``cfg`` with every layout's blocks scaled by ``scale`` (1: the layouts as they are) and, given, a turn
    share of ``turns`` left and ``turns`` right."""
    if turns is not None:
        cfg = replace(cfg, turn_left=turns, turn_right=turns)
    if scale == 1:
        return cfg
    return replace(cfg, layouts=tuple(f"{name.partition('*')[0]}*{scale:g}" for name in cfg.layouts))


def fast_braking(f: TrafficFeatures) -> tuple[float, float, int]:
    """``(mean signed speed change over 5 s of the fast moving vehicles, their share of the moving, count)``."""
    change = f.values[PREDICTED][FAST]
    n = len(change)
    return (float(change.mean()) if n else float("nan")), n / max(len(f.values[PREDICTED]["speed"]), 1), n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0, 1.5, 2.0, 2.5, 3.0])
    parser.add_argument("--turns", type=float, nargs="+", default=[SumoConfig().turn_left], help="p left, p right")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001], help="simulations per scale")
    parser.add_argument("--windows", type=int, default=20, help="scenario windows per simulation")
    parser.add_argument("--fit", choices=REAL_SOURCES, default="av2_sensor", help="the source the pick matches")
    parser.add_argument("--root", help="AV2 data root (default: rl_prior.paths.av2_root)")
    args = parser.parse_args()
    if any(not s > 0 for s in args.scales):
        parser.error("--scales must be positive")
    if any(not 0 <= p <= 0.5 for p in args.turns):
        parser.error("--turns must be in [0, 0.5]")
    candidates = [(s, p) for s in args.scales for p in args.turns]
    label = {c: f"sumo, blocks x{c[0]:g}, turns {c[1]:g}" for c in candidates}

    config = TrafficStatsConfig()
    real = {
        kind: traffic_features(scenes, config) for kind, scenes in real_scenes(list(REAL_SOURCES), args.root).items()
    }
    print("| source | moving | fast share | fast: mean speed change over 5 s, m/s | junction distance p50 / p90 m |")
    print("| --- | ---: | ---: | ---: | ---: |")
    rows = {}
    for kind, f in real.items():
        rows[kind] = f
    for c in candidates:
        cfg = replace(scaled(SumoConfig(), *c), scenarios_per_simulation=args.windows)
        start = time.perf_counter()
        rows[label[c]] = sumo_features(cfg, args.seeds, config)
        print(f"<!-- {label[c]}: simulated and measured in {time.perf_counter() - start:.0f} s -->", flush=True)
    for name, f in rows.items():
        mean, share, n = fast_braking(f)
        jd = f.values[PREDICTED]["junction_distance"]
        p50, p90 = np.percentile(jd, [50, 90]) if len(jd) else (float("nan"),) * 2
        moving = len(f.values[PREDICTED]["speed"])
        print(f"| {name} | {moving} | {share:.3f} | {mean:.2f} (n {n}) | {p50:.1f} / {p90:.1f} |")

    print()
    head = " | ".join(
        f"{k}: W1 junction / fast dv / speed / dv 5 s / left / right / mean normalised" for k in REAL_SOURCES
    )
    print(f"| blocks | turns | {head} |")
    print("| ---: | ---: |" + " ---: |" * len(REAL_SOURCES))
    best = None
    for c in candidates:
        f = rows[label[c]]
        cells = []
        for kind in REAL_SOURCES:
            d = distances(real[kind].values[PREDICTED], f.values[PREDICTED])
            m = mean_normalised_w1(d, FEATURES)
            w1 = [d[k].w1 for k in ("junction_distance", FAST, "speed", "speed_change_5s")]
            w1 += [d[k].w1 for k in ("turn_left", "turn_right")]
            cells.append(" / ".join(f"{x:.{1 if i == 0 else 2}f}" for i, x in enumerate(w1)) + f" / {m:.3f}")
            if kind == args.fit and (best is None or m < best[1]):
                best = (c, m)
        print(f"| {c[0]:g} | {c[1]:g} | " + " | ".join(cells) + " |")
    assert best is not None
    print(f"\npick (smallest mean normalised W1 to {args.fit}): {label[best[0]]} ({best[1]:.3f})")


if __name__ == "__main__":  # simulations may spawn workers
    main()
