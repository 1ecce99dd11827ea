"""Share of logged 5 s waypoints outside the actor-frame raster, on the default SUMO data and the AV2 samples.

Every vehicle the sample builder takes (``VEHICLE_TYPES``, valid at the prediction time, >= 5 history steps)
at every prediction time; its logged waypoints every 0.5 s up to 5 s, in its frame, counted outside
``RasterGrid()`` (the default) and a few alternative extents. The issue's bound: at most 0.5 % outside.

    PYTHONPATH=. RL_PRIOR_DATA_ROOT=/path/to/av2 python benchmarks/grid_extent.py [--sumo-scenarios 160]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from rl_prior.config import DataConfig
from rl_prior.data import (
    SampleConfig,
    ScenarioSource,
    find_av2_forecasting,
    find_av2_sensor_logs,
    load_all,
    load_av2_forecasting,
    load_av2_sensor_log,
    prediction_times,
)
from rl_prior.data.scenario import VEHICLE_TYPES, Scenario
from rl_prior.data.sumo import SumoConfig
from rl_prior.geometry import world_to_actor
from rl_prior.grid import RasterGrid, flat_pixel_index
from rl_prior.paths import av2_root

CANDIDATES = {
    "x [-20, 80), y [-40, 40) (before)": RasterGrid(-20.0, 80.0, -40.0, 40.0),
    "x [-20, 100), y [-40, 40)": RasterGrid(-20.0, 100.0, -40.0, 40.0),
    "x [-16, 96), y [-40, 40)": RasterGrid(-16.0, 96.0, -40.0, 40.0),
}


def waypoints(scenarios: list[Scenario], config: SampleConfig) -> np.ndarray:
    """Actor-frame logged waypoints ``[N, 2]`` (0.5 .. 5 s) of every sampled vehicle."""
    out = []
    for s in scenarios:
        stride = round(config.waypoint_dt / s.dt)
        for t0 in prediction_times(s, config):
            hist = s.valid[:, max(t0 - 10, 0) : t0 + 1].sum(1)
            rows = np.nonzero(s.valid[:, t0] & np.isin(s.actor_types, list(VEHICLE_TYPES)) & (hist >= 5))[0]
            steps = t0 + stride * np.arange(1, config.num_waypoints)
            steps = steps[steps < s.num_steps]
            for r in rows:
                ok = s.valid[r, steps]
                pose = np.array([*s.positions[r, t0], s.headings[r, t0]])
                out.append(world_to_actor(s.positions[r, steps[ok]], pose))
    return np.concatenate(out)


def outside(points: np.ndarray, grid: RasterGrid) -> float:
    _, in_extent = flat_pixel_index(torch.from_numpy(points)[None], grid)  # [N, 2] as one actor's T = N points
    return float((~in_extent).float().mean())


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--sumo-scenarios", type=int, default=DataConfig().num_scenarios)
    args = p.parse_args()
    d = DataConfig()
    config = d.samples  # the training data's sample config
    source = ScenarioSource("sumo", num_scenarios=args.sumo_scenarios, seed=d.scenario_seed, sumo=SumoConfig())
    scenarios, failures = load_all(source)
    sumo = waypoints(scenarios, config)
    root = av2_root()
    av2_scenarios = [load_av2_forecasting(p) for p in find_av2_forecasting(root)]
    av2_scenarios += [load_av2_sensor_log(p) for p in find_av2_sensor_logs(root)]
    av2 = waypoints(av2_scenarios, config)
    print(
        f"waypoints: SUMO default data {len(sumo)} ({len(scenarios)} scenarios, {len(failures)} failed), AV2 "
        f"samples {len(av2)} ({len(av2_scenarios)} forecasting scenarios and sensor logs); grid {RasterGrid()}"
    )
    rows = [("extent", "SUMO outside", "AV2 outside")]
    for name, grid in {**CANDIDATES, "RasterGrid() (default now)": RasterGrid()}.items():
        rows.append((name, f"{outside(sumo, grid):.3%}", f"{outside(av2, grid):.3%}"))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    for r in rows:
        print(" | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))
    far = np.abs(av2).max(0)
    print(f"AV2 max |x|, |y| of a logged waypoint: {far[0]:.1f} m, {far[1]:.1f} m")


if __name__ == "__main__":
    main()
