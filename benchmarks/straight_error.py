"""Where the constant-velocity error of straight traffic is: the default held-out split's straight moving actors
(the library's action labels, as ``data_throughput``), split by whether they approach a red light within their
5 s future (the simulator's ``approaching_red`` events), with each group's constant-velocity ADE.

    python benchmarks/straight_error.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from data_throughput import _moving_labels  # noqa: E402

from rl_prior.config import DataConfig, TrainConfig  # noqa: E402
from rl_prior.data.actions import Action  # noqa: E402
from rl_prior.data.scenario import Scenario  # noqa: E402
from rl_prior.data.sumo import simulate  # noqa: E402
from rl_prior.data.sumo.generate import locate  # noqa: E402
from rl_prior.geometry import world_to_actor  # noqa: E402


def main() -> None:
    d = DataConfig()
    config = d.samples  # the training data's sample config
    by_sim: dict[int, list[int]] = {}
    for n in range(d.scenario_seed, d.scenario_seed + d.num_scenarios):
        sim, i = locate(n, d.sumo)
        by_sim.setdefault(sim, []).append(i)
    scenarios, approach = [], []
    for sim, rows in sorted(by_sim.items()):
        result = simulate(sim, d.sumo)
        for i in rows:
            if isinstance(result.scenarios[i], Scenario):
                scenarios.append(result.scenarios[i])
                approach.append(result.step_events[i]["approaching_red"])
    n_val = max(1, round(d.val_fraction * len(scenarios)))  # the held-out split as build_data draws it
    perm = torch.randperm(len(scenarios), generator=torch.Generator().manual_seed(TrainConfig().seed))
    ade: dict[bool, list[float]] = {True: [], False: []}
    times = np.arange(config.num_waypoints)[:, None] * config.waypoint_dt
    for i in sorted(perm[:n_val].tolist()):
        s = scenarios[i]
        for row, t0, action in _moving_labels(s, config):
            if action != Action.STRAIGHT:
                continue
            steps = t0 + 5 * np.arange(config.num_waypoints)
            pose = np.array([*s.positions[row, t0], s.headings[row, t0]])
            future = world_to_actor(s.positions[row, steps], pose)
            c, sn = np.cos(pose[2]), np.sin(pose[2])
            vx, vy = s.velocities[row, t0]
            velocity = np.array([c * vx + sn * vy, -sn * vx + c * vy])  # actor frame
            err = np.linalg.norm(times * velocity - future, axis=-1)[s.valid[row, steps]]
            ade[bool(approach[i][row, t0 : t0 + 51].any())].append(float(err.mean()))
    every = ade[True] + ade[False]
    print("| straight moving actors (held out) | n | constant-velocity ADE m |")
    print("| --- | ---: | ---: |")
    for key, name in ((True, "approaching a red light within 5 s"), (False, "the rest")):
        print(f"| {name} | {len(ade[key])} | {np.mean(ade[key]):.2f} |")
    print(f"| all | {len(every)} | {np.mean(every):.2f} |")
    print(f"share of the error from red approaches: {sum(ade[True]) / sum(every):.1%}")


if __name__ == "__main__":
    main()
