"""Reward throughput: waypoints per second of the prior reward (Eq. 1 + Eq. 2) for S samples x B actors x T
waypoints on CPU, against the exact computation a user would otherwise write (shapely ``contains_xy`` on each
actor's reachable-lanes and route polygon unions, then the same equations), on the same waypoints.

The masks, polygons and ground truth are real: every AV2 sample vehicle's priors, cycled to B actors; the
waypoints are the logged future plus trajectory-sample-like noise (a per-sample offset shared over t, plus
per-t noise). The shapely path is timed on a subset of the actors (its cost is linear in the waypoints) and
reported as a rate.

    python benchmarks/reward_throughput.py [--samples 50 --actors 1024 --threads 2 --repeats 20]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import shapely
import torch
from _av2_priors import av2_scenes, prediction_time, sdv_by_time
from tensordict import TensorDict

from rl_prior import keys
from rl_prior.geometry import world_to_actor
from rl_prior.grid import RasterGrid, lookup_mask
from rl_prior.maps import ScenarioPriors
from rl_prior.rewards import PriorReward, PriorRewardConfig, reachable_lanes_reward, sdv_route_reward


def real_actors(grid: RasterGrid):
    """Per vehicle with a logged future: masks, actor-frame future, validity, polygon unions."""
    actors = []
    for _, graph, vehicles in av2_scenes():
        sdvs = sdv_by_time(vehicles)
        scenes = {}
        index = graph.index
        for v in vehicles:
            fut = v.future
            if not np.isfinite(fut[1:]).all(-1).any():
                continue
            t = prediction_time(v.track_id)
            if t not in scenes:
                sdv = sdvs.get(t)
                kw = {}
                if sdv is not None:
                    kw = dict(sdv_position=sdv.position, sdv_heading=sdv.heading, sdv_future=sdv.future[1:],
                              sdv_length=sdv.length, sdv_width=sdv.width, sdv_speed=sdv.speed)  # fmt: skip
                scenes[t] = ScenarioPriors(graph, {}, **kw)
            scene = scenes[t]
            pr = scene.actor(v.position, v.heading, v.length, v.width, v.speed)
            pose = np.array([*v.position, v.heading])

            def local_union(lanes, pose=pose, index=index):
                world = shapely.union_all([index.polygons[index.position[lane]] for lane in lanes])
                return shapely.transform(world, lambda c: world_to_actor(c, pose))

            valid = np.isfinite(fut).all(-1)
            local = world_to_actor(np.where(valid[:, None], fut, v.position), pose)
            actors.append((pr.reachable_mask, pr.route_mask, local, valid, local_union(pr.reachable_lanes),
                           local_union(scene.route.lanes)))  # fmt: skip
    return actors


def exact_reward(
    waypoints: np.ndarray, future, valid, reach_poly, route_poly, grid: RasterGrid, cfg
) -> np.ndarray:
    """The same reward, exactly, for one actor: ``waypoints [S, T, 2]`` actor frame."""
    lo, hi = np.array([grid.x_min, grid.y_min]), np.array([grid.x_max, grid.y_max])
    w_ext = ((waypoints >= lo) & (waypoints < hi)).all(-1)
    g_known = valid & ((future >= lo) & (future < hi)).all(-1)
    w_reach = shapely.contains_xy(reach_poly, waypoints[..., 0], waypoints[..., 1])
    w_route = shapely.contains_xy(route_poly, waypoints[..., 0], waypoints[..., 1])
    g_reach = shapely.contains_xy(reach_poly, future[:, 0], future[:, 1]) & g_known
    g_route = shapely.contains_xy(route_poly, future[:, 0], future[:, 1])
    r1 = reachable_lanes_reward(torch.from_numpy(w_reach), torch.from_numpy(g_reach), cfg.r_d).numpy()
    r2 = sdv_route_reward(
        torch.from_numpy(w_route), torch.from_numpy(g_route), cfg.r_tp, cfg.r_fp, cfg.r_tn, cfg.r_fn
    )
    r2 = r2.numpy() * g_known
    return np.where(w_ext, cfg.reach_weight * r1 + cfg.route_weight * r2, 0.0)


def plain_gather_reward(waypoints, sample, grid, cfg):
    """What one writes first with torch: ``lookup_mask`` per mask and the equations, no fusion."""
    reach, route = sample.get(keys.REACHABLE_MASK), sample.get(keys.ROUTE_MASK)
    fut, valid = sample.get(keys.FUTURE), sample.get(keys.FUTURE_VALID)
    g_reach, g_ext = lookup_mask(reach, fut, grid)
    g_route, _ = lookup_mask(route, fut, grid)
    w_reach, w_ext = lookup_mask(reach, waypoints, grid)
    w_route, _ = lookup_mask(route, waypoints, grid)
    known = valid & g_ext
    r1 = reachable_lanes_reward(w_reach, g_reach & known, cfg.r_d)
    r2 = sdv_route_reward(w_route, g_route, cfg.r_tp, cfg.r_fp, cfg.r_tn, cfg.r_fn) * known
    return torch.where(w_ext, cfg.reach_weight * r1 + cfg.route_weight * r2, 0.0)


def interleaved_best(paths: dict, repeats: int) -> tuple[dict[str, float], dict[str, float]]:
    """Best wall-clock and best process-CPU time of each path over ``repeats`` rounds, each round running
    every path once, so that load from other processes on a shared machine hits all paths alike."""
    wall = {name: float("inf") for name in paths}
    cpu = dict(wall)
    for _ in range(repeats):
        for name, fn in paths.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[name] = min(wall[name], time.perf_counter() - t0)
            cpu[name] = min(cpu[name], time.process_time() - c0)
    return wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=50)
    ap.add_argument("--actors", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=11)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--exact-actors", type=int, default=64, help="actors timed on the shapely path")
    ap.add_argument("--no-compile", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    grid, cfg = RasterGrid(), PriorRewardConfig()
    s, b, t = args.samples, args.actors, args.steps
    actors = real_actors(grid)
    pick = [actors[i % len(actors)] for i in range(b)]
    rng = np.random.default_rng(0)
    future = np.stack([a[2] for a in pick]).astype(np.float32)
    valid = np.stack([a[3] for a in pick])
    assert future.shape[1] == t, f"the AV2 futures have {future.shape[1]} waypoints, not --steps {t}"
    offset = rng.normal(0, 2.0, size=(s, b, 1, 2)) * np.linspace(0, 1, t)[None, None, :, None]
    waypoints = (future[None] + offset + rng.normal(0, 0.5, size=(s, b, t, 2))).astype(np.float32)
    sample = TensorDict(
        {
            keys.REACHABLE_MASK: torch.from_numpy(np.stack([a[0] for a in pick])),
            keys.ROUTE_MASK: torch.from_numpy(np.stack([a[1] for a in pick])),
            keys.FUTURE: torch.from_numpy(future),
            keys.FUTURE_VALID: torch.from_numpy(valid),
        },
        batch_size=[b],
    )
    wp = torch.from_numpy(waypoints)
    n = s * b * t
    eager = PriorReward(grid=grid, config=cfg)
    ref = eager(wp, sample)
    paths = {"PriorReward (eager)": lambda: eager(wp, sample)}
    if not args.no_compile:
        compiled = PriorReward(grid=grid, config=cfg, compile=True)
        t0 = time.perf_counter()
        out = compiled(wp, sample)
        print(f"torch.compile warm-up (first call): {time.perf_counter() - t0:.1f} s")
        torch.testing.assert_close(out, ref)
        paths["PriorReward (compile=True)"] = lambda: compiled(wp, sample)
    torch.testing.assert_close(plain_gather_reward(wp, sample, grid, cfg).to(ref.dtype), ref)
    paths["plain torch gathers (lookup_mask x 4)"] = lambda: plain_gather_reward(wp, sample, grid, cfg)

    m = min(args.exact_actors, b)

    def exact():
        return [
            exact_reward(
                waypoints[:, i].astype(np.float64), future[i], valid[i], pick[i][4], pick[i][5], grid, cfg
            )
            for i in range(m)
        ]

    exact_out = exact()
    mism = sum(int((np.abs(exact_out[i] - ref[:, i].numpy()) > 1e-5).sum()) for i in range(m))
    exact_name = f"shapely contains_xy exact (timed on {m} actors, scaled to {b})"
    paths[exact_name] = exact
    best, cpu = interleaved_best(paths, args.repeats)
    best[exact_name] *= b / m
    cpu[exact_name] *= b / m
    t_exact = best[exact_name]
    ovx = 100.0 * eager.counts.out_of_extent / max(eager.counts.waypoints, 1)

    print(f"\nS={s} B={b} T={t} ({n:,} waypoints per call), threads={args.threads}, {len(actors)} distinct "
          f"real AV2 actors; {ovx:.2f}% of waypoints outside the raster extent")  # fmt: skip
    print(f"raster vs exact: {mism} of {m * s * t:,} waypoint rewards differ (near lane edges)")
    print(f"load average (1 min) at the end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print("| path | ms per call (wall) | waypoints/s (wall) | vs shapely exact | CPU ms per call |")
    print("|---|---|---|---|---|")
    for name, sec in best.items():
        print(f"| {name} | {sec * 1e3:.2f} | {n / sec:.3g} | {t_exact / sec:.1f}x | {cpu[name] * 1e3:.2f} |")


if __name__ == "__main__":
    main()
