"""The AV2 samples as the map-prior tests and benchmarks need them: per sample, its lane graph and the vehicles'
states at prediction times with their logged futures, read through the library's own readers
(``rl_prior.data.load_av2_forecasting`` / ``load_av2_sensor_log``) so no parsing is repeated here."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rl_prior.data import load_av2_forecasting, load_av2_sensor_log
from rl_prior.data.scenario import VEHICLE_TYPES, Scenario
from rl_prior.maps.lane_graph import LaneGraph

FORECASTING_STEPS = (49,)  # the last observed step (10 Hz)
SENSOR_LOG_STEPS = (20, 50, 80, 100)  # several prediction times per ~15 s log
WAYPOINT_STRIDE = 5  # 0.5 s between waypoints
T = 11  # waypoints 0..5 s


@dataclass(frozen=True)
class VehicleState:
    track_id: str  # the SDV's starts with "AV"; "<track>@<step>" where a sample has several prediction times
    position: np.ndarray  # [2] world
    heading: float
    speed: float
    future: np.ndarray  # [T, 2] world, NaN where not logged; row 0 = the current position
    length: float = 4.5
    width: float = 2.0


def scenario_vehicles(scenario: Scenario, steps: tuple[int, ...], tag_steps: bool) -> list[VehicleState]:
    """Vehicles (and the SDV, as ``AV``) valid at each of ``steps``."""
    vehicle = np.isin(scenario.actor_types, [int(t) for t in VEHICLE_TYPES])
    out = []
    for k in steps:
        fut = k + WAYPOINT_STRIDE * np.arange(T)
        inside = fut < scenario.num_steps
        for row in np.flatnonzero(scenario.valid[:, k] & (vehicle | (np.arange(len(vehicle)) == scenario.sdv_index))):
            future = np.full((T, 2), np.nan)
            logged = inside.copy()
            logged[inside] = scenario.valid[row, fut[inside]]
            future[logged] = scenario.positions[row, fut[logged]]
            name = "AV" if row == scenario.sdv_index else str(scenario.track_ids[row])
            length, width = scenario.box_sizes[row]
            out.append(
                VehicleState(
                    f"{name}@{k}" if tag_steps else name,
                    scenario.positions[row, k].copy(),
                    float(scenario.headings[row, k]),
                    float(np.linalg.norm(scenario.velocities[row, k])),
                    future,
                    float(length),
                    float(width),
                )
            )
    return out


def av2_samples(root: Path) -> list[tuple[str, LaneGraph, list[VehicleState]]]:
    """``(name, lane graph, vehicles)`` for every AV2 sample with tracks (forecasting, then sensor logs)."""
    out = []
    for d in sorted((root / "forecasting").iterdir()):
        s = load_av2_forecasting(d)
        out.append((d.name, s.lane_graph, scenario_vehicles(s, FORECASTING_STEPS, tag_steps=False)))
    for d in sorted((root / "sensor_logs").iterdir()):
        s = load_av2_sensor_log(d)
        out.append((d.name, s.lane_graph, scenario_vehicles(s, SENSOR_LOG_STEPS, tag_steps=True)))
    return out


def map_archives(root: Path) -> list[tuple[str, Path]]:
    """``(name, map archive)`` of every AV2 sample."""
    forecasting = [(d.name, next(d.glob("log_map_archive_*.json"))) for d in sorted((root / "forecasting").iterdir())]
    sensor = [
        (d.name, next((d / "map").glob("log_map_archive_*.json"))) for d in sorted((root / "sensor_logs").iterdir())
    ]
    return forecasting + sensor
