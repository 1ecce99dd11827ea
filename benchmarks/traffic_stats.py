"""Traffic statistics side by side: per source and actor group, the distributions that matter to a forecaster
(``rl_prior.data.traffic_stats`` defines each feature, the actors and the distances), and the Wasserstein-1
distance of each pair of sources per feature, raw and normalised by the reference's IQR.

    python benchmarks/traffic_stats.py                      # SUMO held-out, AV2 forecasting, AV2 sensor logs
    python benchmarks/traffic_stats.py --source sumo --source av2_sensor --sumo-scenarios 120 --json out.json

SUMO by default: the default training config's held-out scenarios (``DataConfig``: its scenarios, split as
``build_data`` splits them); ``--sumo-scenarios N``: scenarios 0..N-1 instead. AV2: every scenario under the
data root (``--root``, else ``rl_prior.paths.av2_root``). In a pair the reference (whose IQR normalises W1)
is the recorded source, or the one given first when both are recorded or both simulated.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict
from itertools import combinations

import numpy as np
import torch

from rl_prior.config import DataConfig
from rl_prior.data.samples import SampleConfig, eligible_actors, prediction_times
from rl_prior.data.scenario import VEHICLE_TYPES, Scenario
from rl_prior.data.sources import SOURCES, ScenarioSource, iter_scenarios
from rl_prior.data.splits import split_samples
from rl_prior.data.traffic_stats import (
    GROUPS,
    TrafficFeatures,
    TrafficStatsConfig,
    distances,
    feature_unit,
    mean_normalised_w1,
    summarize,
    traffic_features,
)

SIMULATED = ("sumo",)


def has_samples(s: Scenario, config: SampleConfig) -> bool:
    """Whether ``build_samples`` (train mode) yields any sample of ``s``: the scenarios the split draws from."""
    vehicle = np.isin(s.actor_types, [int(t) for t in VEHICLE_TYPES])
    return any((vehicle & eligible_actors(s, t0, config, "train")).any() for t0 in prediction_times(s, config))


def load(kind: str, root: str | None, sumo_scenarios: int | None) -> tuple[list[Scenario], str, int]:
    """The scenarios of a source, what they are, and how many failed to load."""
    if kind == "sumo":
        d = DataConfig()
        n = d.num_scenarios if sumo_scenarios is None else sumo_scenarios
        source = ScenarioSource(kind="sumo", num_scenarios=n, seed=d.scenario_seed, sumo=d.sumo)
    else:
        source = ScenarioSource(kind=kind, root=root)
    scenes, failed = [], 0
    for _, result in iter_scenarios(source):
        if isinstance(result, Scenario):
            scenes.append(result)
        else:
            failed += 1
    if kind != "sumo" or sumo_scenarios is not None:
        return scenes, f"{len(scenes)} scenarios", failed
    with_samples = [i for i, s in enumerate(scenes) if has_samples(s, SampleConfig())]
    index = torch.tensor(with_samples)
    _, val, why = split_samples(index, [str(i) for i in range(len(scenes))], None, d.val_fraction, d.split_seed)
    if why:
        raise SystemExit(f"SUMO: no held-out scenarios: {why}")
    held_out = [scenes[i] for i in sorted(index[val].tolist())]
    what = f"{len(held_out)} held-out of {len(scenes)} scenarios (val_fraction {d.val_fraction}, seed {d.split_seed})"
    return held_out, what, failed


def reference_first(a: str, b: str) -> tuple[str, str]:
    """The pair with its reference first: the recorded source, else ``a``."""
    return (b, a) if a in SIMULATED and b not in SIMULATED else (a, b)


def fmt(x: float) -> str:
    return "n.a." if x is None or not math.isfinite(x) else f"{x:.3g}"


def feature_table(group: str, features: dict[str, TrafficFeatures], names: tuple[str, ...]) -> list[str]:
    lines = [
        f"**{group}**: " + "; ".join(f"{k}: {_counts(f, group)}" for k, f in features.items()),
        "",
        "| feature | unit | source | count | mean | p10 | p50 | p90 |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name in names:
        for kind, f in features.items():
            values = f.values[group].get(name)
            if values is None:
                lines.append(f"| {name} | {feature_unit(name)} | {kind} | n.a. | | | | |")
                continue
            s = summarize(values)
            lines.append(
                f"| {name} | {feature_unit(name)} | {kind} | {s.count} | {fmt(s.mean)} | {fmt(s.p10)} | "
                f"{fmt(s.p50)} | {fmt(s.p90)} |"
            )
    return lines


def _counts(f: TrafficFeatures, group: str) -> str:
    c = f.counts[group]
    return f"{c['actor_samples']} actor-samples, {c['moving']} moving, {c['off_map']} off-map, {c['with_leader']} led"


def distance_table(group: str, features: dict[str, TrafficFeatures], names: tuple[str, ...]) -> tuple[list[str], dict]:
    pairs = [reference_first(a, b) for a, b in combinations(features, 2)]
    result = {
        f"{ref} vs {other}": distances(features[ref].values[group], features[other].values[group])
        for ref, other in pairs
    }
    head = " | ".join(f"{p}: W1 / normalised" for p in result)
    lines = [f"| feature ({group}) | {head} |", "| --- |" + " ---: |" * len(result)]
    for name in names:
        cells = [f"{fmt(d[name].w1)} / {fmt(d[name].normalised)}" if name in d else "n.a." for d in result.values()]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("| mean normalised | " + " | ".join(fmt(mean_normalised_w1(d)) for d in result.values()) + " |")
    as_json = {
        pair: {"features": {k: asdict(v) for k, v in d.items()}, "mean_normalised_w1": mean_normalised_w1(d)}
        for pair, d in result.items()
    }
    return lines, as_json


def _finite(obj):  # JSON has no NaN: null
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", action="append", choices=SOURCES, help="repeat; default: every source")
    parser.add_argument("--sumo-scenarios", type=int, help="SUMO scenarios 0..N-1 instead of the held-out split")
    parser.add_argument("--root", help="AV2 data root (default: rl_prior.paths.av2_root)")
    parser.add_argument("--group", action="append", choices=GROUPS, help="repeat; default: those with moving actors")
    parser.add_argument("--json", help="write the summaries and distances here")
    args = parser.parse_args()
    kinds = list(dict.fromkeys(args.source or SOURCES))
    config = TrafficStatsConfig()
    features: dict[str, TrafficFeatures] = {}
    described: dict[str, dict] = {}
    for kind in kinds:
        start = time.perf_counter()
        scenes, what, failed = load(kind, args.root, args.sumo_scenarios)
        loaded = time.perf_counter()
        features[kind] = traffic_features(scenes, config)
        done = time.perf_counter()
        described[kind] = {"scenarios": what, "failed": failed, "counts": features[kind].counts}
        print(
            f"{kind}: {what}, {failed} failed to load; loaded in {loaded - start:.1f} s, features {done - loaded:.1f} s"
        )
    names = config.feature_names()
    groups = args.group or [g for g in GROUPS if any(f.counts[g]["moving"] for f in features.values())]
    out = {"config": asdict(config), "sources": described, "summaries": {}, "distances": {}}
    for group in groups:
        print()
        print("\n".join(feature_table(group, features, names)))
        out["summaries"][group] = {
            kind: {name: asdict(summarize(v)) for name, v in f.values[group].items()} for kind, f in features.items()
        }
        if len(features) > 1:
            lines, out["distances"][group] = distance_table(group, features, names)
            print()
            print("\n".join(lines))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(_finite(out), fh, indent=1, default=str)
        print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
