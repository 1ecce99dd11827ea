"""Planner cost per scene: every cost term of ``plan_scene`` for P proposals x S samples x A actors x T steps
on CPU, against the brute-force shapely reference of its collision checker (every (proposal, sample, actor,
t) box pair intersected as polygons) on the same boxes, and the two checkers' agreement.

The scene is real: a simulator scene of the default data (the first seed and prediction time with at least
A other actors present; the A nearest the SDV are kept); each actor's S forecast samples are its logged
future plus trajectory-sample-like noise (an offset growing with t, shared over t within a sample, plus
per-t noise). A second agreement figure covers random dense scenes (boxes scattered around the proposals).

    python benchmarks/planner.py [--samples 50 --actors 30 --threads 2 --repeats 10]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from rl_prior.data.scenario import Scenario
from rl_prior.data.sumo import simulate
from rl_prior.geometry import world_to_actor
from rl_prior.planning import Obstacles, PlannerConfig, plan_scene, scene_from_scenario
from rl_prior.planning.collision import collision_flags, collision_flags_reference, flags_from_hits
from rl_prior.planning.costs import cost_terms
from rl_prior.planning.planner import make_scene_proposals


def real_scene(num_actors: int, num_samples: int, seed: int = 0):
    """(scene, obstacles) of the first simulator scene with ``num_actors`` actors present (module doc)."""
    gen = torch.Generator().manual_seed(seed)
    scenarios = (s for seed in range(40) for s in simulate(seed).scenarios if isinstance(s, Scenario))
    for sc in scenarios:
        for t0 in range(10, sc.num_steps - 50, 10):
            scene = scene_from_scenario(sc, t0)
            if int(scene.present.sum()) < num_actors:
                continue
            rows = scene.actor_track[scene.present]
            dist = torch.linalg.vector_norm(scene.actor_boxes[scene.present, 0, :2], dim=-1)
            rows = rows[dist.argsort()[:num_actors]].numpy()
            steps = np.clip(t0 + 5 * np.arange(11), 0, sc.num_steps - 1)
            pose = np.concatenate([sc.positions[rows, t0], sc.headings[rows, t0, None]], -1)
            future = torch.from_numpy(world_to_actor(sc.positions[rows[:, None], steps], pose[:, None]))
            t = torch.arange(11, dtype=torch.float64)[:, None] * 0.1
            noise = torch.randn(num_samples, len(rows), 1, 2, generator=gen, dtype=torch.float64) * t
            noise = noise + 0.2 * torch.randn(num_samples, len(rows), 11, 2, generator=gen, dtype=torch.float64)
            samples = future[None] + noise
            keep_rows = torch.from_numpy(rows)
            obstacles = Obstacles.from_forecasts(scene, keep_rows, samples, torch.from_numpy(pose))
            present = torch.isin(scene.actor_track[obstacles.actor], keep_rows)
            obstacles = Obstacles(obstacles.boxes[:, present], obstacles.valid[:, present], obstacles.actor[present],
                                  obstacles.forecast[present])  # fmt: skip
            return scene, obstacles
    raise RuntimeError(f"no simulator scene with {num_actors} actors in seeds 0..39")


def random_boxes(P: int, S: int, A: int, T: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Dense random scenes: proposals along +x, actors scattered over them (about 4 % of pairs overlap)."""
    ego = torch.zeros(P, T, 5)
    ego[..., 0] = torch.rand(P, 1, generator=gen) * 5 + torch.arange(T) * 5
    ego[..., 1] = torch.randn(P, 1, generator=gen) * 2
    ego[..., 2] = torch.randn(P, T, generator=gen) * 0.1
    ego[..., 3], ego[..., 4] = 4.5, 2.0
    act = torch.zeros(S, A, T, 5)
    act[..., 0] = torch.rand(1, A, 1, generator=gen) * 60 + torch.randn(S, A, T, generator=gen)
    act[..., 1] = torch.randn(1, A, 1, generator=gen) * 8 + 0.5 * torch.randn(S, A, T, generator=gen)
    act[..., 2] = torch.rand(S, A, T, generator=gen) * 6.3
    act[..., 3] = 1.0 + 4.0 * torch.rand(1, A, 1, generator=gen)
    act[..., 4] = 0.7 + 1.5 * torch.rand(1, A, 1, generator=gen)
    return ego, act


def median_time(fn, repeats: int) -> tuple[float, float]:
    """Median wall time and median process CPU time (all threads) of ``fn``, seconds."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return float(np.median(wall)), float(np.median(cpu))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=50)
    parser.add_argument("--actors", type=int, default=30)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = PlannerConfig()
    scene, obstacles = real_scene(args.actors, args.samples)
    proposals = make_scene_proposals(scene, config.proposals)
    P, (S, A, T) = proposals.xy.shape[0], obstacles.boxes.shape[:3]
    plan_s, plan_cpu = median_time(lambda: plan_scene(scene, obstacles, config), args.repeats)
    ego = proposals.boxes(*scene.sdv_size).float()
    boxes = obstacles.boxes.float()
    vec_s, vec_cpu = median_time(lambda: collision_flags(ego, boxes, obstacles.valid), args.repeats)
    t, c = time.perf_counter(), time.process_time()
    reference = collision_flags_reference(ego, boxes, obstacles.valid)
    ref_s, ref_cpu = time.perf_counter() - t, time.process_time() - c
    flags = flags_from_hits(cost_terms(proposals, scene, obstacles)[1], tuple(reference.shape))
    agree = float((flags == reference).double().mean())
    gen = torch.Generator().manual_seed(0)
    agree_random, pairs, hits = [], 0, 0
    for _ in range(3):
        e, a = random_boxes(P, S, A, T, gen)
        f, r = collision_flags(e, a), collision_flags_reference(e, a)
        agree_random.append(float((f == r).double().mean()))
        pairs, hits = pairs + f.numel(), hits + int(r.sum())
    print(f"scene {scene.scenario_id}@{scene.time_index}: P={P} proposals x S={S} samples x A={A} actors x T={T}")
    print(f"{args.threads} threads, median of {args.repeats}; load average {os.getloadavg()[0]:.1f}\n")
    print("| figure | wall | process CPU | target |")
    print("| --- | ---: | ---: | --- |")
    print(f"| planner cost per scene, every term (`plan_scene`) | {plan_s * 1e3:.1f} ms | {plan_cpu * 1e3:.1f} ms "
          "| <= 100 ms |")  # fmt: skip
    print(f"| collision checker alone, vectorised | {vec_s * 1e3:.1f} ms | {vec_cpu * 1e3:.1f} ms | |")
    print(f"| collision checker, shapely brute force | {ref_s * 1e3:.0f} ms | {ref_cpu * 1e3:.0f} ms | |")
    print(f"| speed-up of the planner cost over the shapely checker alone | {ref_s / plan_s:.1f}x "
          f"| {ref_cpu / plan_cpu:.1f}x | >= 20x |")  # fmt: skip
    print(f"| agreement with shapely, real scene ({int(reference.sum())} overlapping of {reference.numel()}) "
          f"| {100 * agree:.4f} % | | >= 99.9 % |")  # fmt: skip
    print(f"| agreement with shapely, 3 random dense scenes ({hits} overlapping of {pairs}) "
          f"| {100 * min(agree_random):.4f} % (min) | | >= 99.9 % |")  # fmt: skip


if __name__ == "__main__":
    main()
