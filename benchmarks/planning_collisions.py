"""Why the planner collides: every collision of the plans of each forecaster on the held-out scenes, broken
down by ``rl_prior.planning.metrics.CollisionKind``, by where and with whom.

For the run directories given (default: the main job's ``runs/mtp_only/seed0`` and
``runs/reinforce_reach_route/seed0``), each run's policy (50 smooth samples per vehicle) and, on the first
run's held-out split, the baselines (``rl_prior.baselines``) and the oracle (``ORACLE``: every actor's logged
future) plan every held-out scene with the default planner. Per row, the paper's collision % and the at-fault
one, then per collision event (one per colliding actor, at its first overlapping step):

- kind: ``REAR`` (hit from behind in its lane, not faster), of those the ones by an actor directly behind the
  SDV at the prediction time (``Obstacles.follower``: the planner leaves them out of its cost), ``ALREADY``
  (overlapping in the log at t = 0), ``FRONT``, ``SIDE``;
- at a junction: the SDV's centre at that step on an intersection lane (``LaneSegment.is_intersection``);
- the actor's type (``ActorType``), and whether it was present at the prediction time;
- of the colliding scenes, those whose plan is slower at 5 s than the logged SDV by more than 2 m/s.

With ``--figures DIR`` the first ``--per-row`` colliding scenes of each trained row are drawn as Fig. 6
(``plot_plan_comparison``: that row beside the oracle on the same scene).

Run (repo root): ``OMP_NUM_THREADS=1 python benchmarks/planning_collisions.py [RUN ...] [--figures DIR]``
"""

from __future__ import annotations

import argparse
import collections
import functools
import os
from pathlib import Path

import torch

from rl_prior import keys
from rl_prior.baselines import BASELINES
from rl_prior.data.scenario import ActorType
from rl_prior.evaluate import ORACLE_ROW, load_run
from rl_prior.maps.raster import lane_mask
from rl_prior.planning.costs import lookup
from rl_prior.planning.evaluate import (
    ORACLE,
    SCENE_KEY,
    SceneLoader,
    SceneRecord,
    evaluate_planning,
    policy_forecaster,
)
from rl_prior.planning.figures import plot_plan_comparison
from rl_prior.planning.metrics import AT_FAULT, CollisionKind, collision_events
from rl_prior.planning.scene import Obstacles

CHUNK = 40  # scenes per evaluate_planning call: the records of a chunk are held at once
SLOWER_MPS = 2.0


def scene_keys(data) -> list[int]:  # noqa: ANN001 (RunData)
    idx = data.val_index
    key = data.samples.get(keys.SCENARIO_INDEX)[idx] * SCENE_KEY + data.samples.get(keys.TIME_INDEX)[idx]
    return sorted(set(key.tolist()))


def events_of(record: SceneRecord, scenario) -> list[dict]:  # noqa: ANN001 (Scenario)
    """One dict per collision event of the record's plan (module docstring)."""
    scene, plan = record.scene, record.plan
    events = collision_events(scene, plan.xy, plan.heading).tolist()
    if not events:
        return []
    graph = scenario.lane_graph
    intersection = {s.id for s in graph.segments.values() if s.is_intersection}
    junction = lane_mask(graph, intersection, scene.sdv_pose, scene.grid).astype(bool)
    junction = lookup(torch.from_numpy(junction), plan.xy, scene.grid)
    follower = Obstacles.ground_truth(scene).follower
    return [
        {
            "kind": CollisionKind(kind),
            "follower": bool(follower[a]),
            "junction": bool(junction[t]),
            "type": ActorType(int(scenario.actor_types[int(scene.actor_track[a])])).name.lower(),
            "present": bool(scene.present[a]),
        }
        for a, t, kind in events
    ]


def slower(record: SceneRecord) -> bool:
    """Whether the plan's speed over the last step is below the logged SDV's by more than ``SLOWER_MPS``."""
    scene, xy = record.scene, record.plan.xy
    if not scene.sdv_logged_valid[-2:].all():
        return False
    speed = lambda p: float(torch.linalg.vector_norm(p[-1] - p[-2])) / scene.dt  # noqa: E731
    return speed(xy) < speed(scene.sdv_logged) - SLOWER_MPS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="*", default=["runs/mtp_only/seed0", "runs/reinforce_reach_route/seed0"])
    parser.add_argument("--figures", default=None, help="folder for Fig. 6 of colliding scenes vs the oracle")
    parser.add_argument("--per-row", type=int, default=3)
    args = parser.parse_args()
    jobs = []
    for i, run in enumerate(args.runs):
        policy, cfg, data = load_run(run)
        forecasters = {cfg.experiment: policy_forecaster(policy, 50, seed=cfg.seed)}
        if i == 0:
            forecasters.update({**BASELINES, ORACLE_ROW: ORACLE})
        jobs.append((cfg, data, forecasters))
    table, colliding = {}, {}
    for cfg, data, forecasters in jobs:
        loader = SceneLoader(data.source, data.cache_path)
        load = functools.lru_cache(maxsize=None)(loader.load)  # every forecaster plans the same scenarios
        all_keys = scene_keys(data)
        for name, forecaster in forecasters.items():
            per_scene, events, slow, hits = {}, [], 0, []
            for start in range(0, len(all_keys), CHUNK):
                chunk = set(all_keys[start : start + CHUNK])
                r = evaluate_planning(
                    forecaster, data.samples, data.val_index, load, data.grid, scenes=chunk, records=chunk
                )
                per_scene.update(r.per_scene)
                for key, record in r.records.items():
                    found = events_of(record, load(key // SCENE_KEY))
                    events += found
                    if found:
                        hits.append(key)
                        slow += slower(record)
            n = len(per_scene)
            table[name] = (n, per_scene, events, slow)
            colliding[name] = (cfg, data, load, forecaster, hits)
            print(f"{name}: {n} scenes planned, {len(hits)} colliding", flush=True)
    print(f"\nload average {os.getloadavg()[0]:.1f}; one event per colliding actor, at its first overlapping step\n")
    print(
        "| row | scenes | collision 5 s % (paper) | at-fault collision 5 s % | events | REAR (by the follower at t0) "
        "| ALREADY | FRONT | SIDE | at a junction: all / at fault | actor types (at fault) | appeared after t0 "
        f"| colliding plans slower at 5 s than logged by > {SLOWER_MPS:.0f} m/s |"
    )
    print("| --- |" + " ---: |" * 12)
    for name, (n, per_scene, events, slow) in table.items():
        paper = 100 * sum(m["collision"] for m in per_scene.values()) / n
        fault = 100 * sum(m["at_fault_collision"] for m in per_scene.values()) / n
        kinds = collections.Counter(e["kind"] for e in events)
        rear_follower = sum(e["kind"] == CollisionKind.REAR and e["follower"] for e in events)
        at_fault = [e for e in events if e["kind"] in AT_FAULT]
        junction = f"{sum(e['junction'] for e in events)} / {sum(e['junction'] for e in at_fault)}"
        types = collections.Counter(e["type"] for e in events)
        types_fault = collections.Counter(e["type"] for e in at_fault)
        types_cell = ", ".join(f"{t} {c} ({types_fault.get(t, 0)})" for t, c in types.most_common())
        late = sum(not e["present"] for e in events)
        scenes_hit = sum(m["collision"] for m in per_scene.values())
        print(
            f"| {name} | {n} | {paper:.1f} | {fault:.1f} | {len(events)} | {kinds[CollisionKind.REAR]} "
            f"({rear_follower}) | {kinds[CollisionKind.ALREADY]} | {kinds[CollisionKind.FRONT]} "
            f"| {kinds[CollisionKind.SIDE]} | {junction} | {types_cell or '-'} | {late} | {slow} of {scenes_hit:.0f} |"
        )
    if args.figures:
        for name, (_, data, load, forecaster, hits) in colliding.items():
            if name in BASELINES or name == ORACLE_ROW:
                continue
            for key in hits[: args.per_row]:
                records = [
                    evaluate_planning(
                        f, data.samples, data.val_index, load, data.grid, scenes={key}, records={key}
                    ).records[key]
                    for f in (forecaster, ORACLE)
                ]
                path = Path(args.figures) / f"{name}_{key // SCENE_KEY}_{key % SCENE_KEY}.png"
                plot_plan_comparison(records, [name, "oracle"], path)
                print(f"wrote {path}")


if __name__ == "__main__":
    main()
