"""Per-actor cost of the map priors on the AV2 samples, with a breakdown, to size the data pipeline.

Per scenario (prediction time): traffic rules (graph pruning) and the SDV route. Per actor: lane association,
reachable lanes (bounded search), rasterising the reachable-lanes and SDV-route masks, and, reported apart,
the relaxations' distance fields and the model's input raster. Single process, one thread; each repeat on a
fresh lane index, so no answer the index keeps (``LaneIndex.remember``) carries over from the last.

    python benchmarks/map_priors_cost.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import time
from collections import defaultdict

import cv2
import numpy as np
from _av2_priors import av2_scenes, prediction_time, sdv_by_time

from rl_prior.grid import RasterGrid
from rl_prior.maps import ScenarioPriors, associate_lanes, input_raster, reachable_lanes
from rl_prior.maps.raster import centerline_distance_field, lane_mask, reachable_distance_field
from rl_prior.maps.rules import apply_traffic_rules


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    grid = RasterGrid()
    scenes = av2_scenes()
    best: dict[str, float] = defaultdict(lambda: float("inf"))
    n_actors = n_scenes = 0
    for rep in range(args.repeats):
        for _, graph, _ in scenes:  # a fresh index per repeat: no answer kept from the last (LaneIndex.remember)
            graph.__dict__.pop("index", None)
            graph.index  # noqa: B018  built once per map (reported separately below)
        tot: dict[str, float] = defaultdict(float)
        n_actors = n_scenes = 0
        for _, graph, vehicles in scenes:
            sdvs = sdv_by_time(vehicles)
            by_time = defaultdict(list)
            for v in vehicles:
                by_time[prediction_time(v.track_id)].append(v)
            for t, actors in by_time.items():
                sdv = sdvs.get(t)
                t0 = time.perf_counter()
                apply_traffic_rules(graph, {})
                t1 = time.perf_counter()
                scene = ScenarioPriors(graph, {}, sdv_position=sdv.position, sdv_heading=sdv.heading,
                                       sdv_future=sdv.future[1:], sdv_speed=sdv.speed)  # fmt: skip
                t2 = time.perf_counter()
                tot["scenario: traffic rules alone (included above)"] += t1 - t0
                tot["scenario: ScenarioPriors (traffic rules + SDV route)"] += t2 - t1
                n_scenes += 1
                for v in actors:
                    pose = np.array([*v.position, v.heading])
                    s0 = time.perf_counter()
                    assoc = associate_lanes(graph, v.position, v.heading, v.length, v.width)
                    s1 = time.perf_counter()
                    lanes = reachable_lanes(graph, scene.edges, assoc, v.position, v.speed)
                    s2 = time.perf_counter()
                    reach = lane_mask(graph, lanes, pose, grid)
                    lane_mask(graph, scene.route.lanes, pose, grid)
                    s3 = time.perf_counter()
                    centerline_distance_field(graph, lanes, pose, grid)
                    reachable_distance_field(reach, grid)
                    s4 = time.perf_counter()
                    input_raster(graph, {}, v.position, v.heading, grid)
                    s5 = time.perf_counter()
                    tot["actor: lane association"] += s1 - s0
                    tot["actor: reachable lanes (search)"] += s2 - s1
                    tot["actor: rasterise reachable + route masks"] += s3 - s2
                    tot["actor: distance fields (relaxations, optional)"] += s4 - s3
                    tot["actor: input raster (7 channels)"] += s5 - s4
                    n_actors += 1
        for k, v in tot.items():
            best[k] = min(best[k], v)
        print(f"repeat {rep + 1}/{args.repeats} done")
    t0 = time.perf_counter()
    for _, graph, _ in scenes:
        graph.__dict__.pop("index", None)
        graph.index  # noqa: B018
    t_index = time.perf_counter() - t0
    per_actor = {k: v / n_actors for k, v in best.items()}
    core = sum(v for k, v in per_actor.items() if k.startswith("actor") and "optional" not in k and "input" not in k)
    scen = best["scenario: ScenarioPriors (traffic rules + SDV route)"] / n_scenes
    per_scene_actors = n_actors / n_scenes
    full = scen + per_scene_actors * (core + per_actor["actor: input raster (7 channels)"])
    print(f"\n{n_actors} actor states in {n_scenes} scenario prediction times ({len(scenes)} AV2 maps); grid "
          f"{grid.shape[0]}x{grid.shape[1]} at {grid.resolution} m; best of {args.repeats}; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")  # fmt: skip
    print("| stage | ms |\n|---|---|")
    print(f"| map index (polygons, STRtree), per map | {1e3 * t_index / len(scenes):.2f} |")
    for k in sorted(best):
        if k.startswith("scenario"):
            print(f"| {k}, per scenario | {1e3 * best[k] / n_scenes:.3f} |")
    for k, v in per_actor.items():
        if k.startswith("actor"):
            print(f"| {k}, per actor | {1e3 * v:.3f} |")
    print(f"| **association + reachability + masks, per actor** | **{1e3 * core:.3f}** |")
    print(f"| (+ per-scenario part: {1e3 * scen:.3f} ms once per scenario) | |")
    print(
        f"\nsizing: {per_scene_actors:.0f} vehicle states per scenario -> {1e3 * full:.1f} ms per scenario "
        f"for priors + input raster = {1 / full:.1f} scenarios/s/core; 250k scenarios: "
        f"{250e3 * full / 3600:.1f} core-hours ({250e3 * full / 3600 / 16 * 60:.0f} min on 16 cores)"
    )


if __name__ == "__main__":
    main()
