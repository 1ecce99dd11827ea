"""A deliberately minimal reader of AV2 tracks for the map-prior tests and benchmarks: the vehicles' states at
a prediction time and their logged future, from the forecasting parquet and from the sensor-log cuboids. Not a
scenario reader (that is ``rl_prior.data``): no validation beyond what these checks need. AV2 forecasting has
no box sizes; a 4.5 m x 2.0 m car box is assumed there.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

PREDICTION_STEP = 49  # the last observed step (10 Hz)
WAYPOINT_STRIDE = 5  # 0.5 s between waypoints
T = 11  # waypoints 0..5 s


@dataclass(frozen=True)
class VehicleState:
    track_id: str
    position: np.ndarray  # [2] world
    heading: float
    speed: float
    future: np.ndarray  # [T, 2] world, NaN where not logged; row 0 = the current position
    length: float = 4.5
    width: float = 2.0


def scenario_files(scenario_dir: Path) -> tuple[Path, Path]:
    return next(scenario_dir.glob("scenario_*.parquet")), next(scenario_dir.glob("log_map_archive_*.json"))


def vehicles_at_prediction_time(parquet: Path, object_types=("vehicle", "bus")) -> list[VehicleState]:
    df = pd.read_parquet(
        parquet,
        columns=[
            "track_id",
            "object_type",
            "timestep",
            "position_x",
            "position_y",
            "heading",
            "velocity_x",
            "velocity_y",
        ],
    )
    df = df[df.object_type.isin(object_types) | (df.track_id == "AV")]
    out = []
    steps = PREDICTION_STEP + WAYPOINT_STRIDE * np.arange(T)
    for track_id, g in df.groupby("track_id", sort=True):
        g = g.set_index("timestep")
        if PREDICTION_STEP not in g.index:
            continue
        now = g.loc[PREDICTION_STEP]
        future = np.full((T, 2), np.nan)
        present = np.isin(steps, g.index)
        future[present] = g.loc[steps[present], ["position_x", "position_y"]].to_numpy()
        out.append(
            VehicleState(
                str(track_id),
                np.array([now.position_x, now.position_y]),
                float(now.heading),
                float(np.hypot(now.velocity_x, now.velocity_y)),
                future,
            )
        )
    return out


SENSOR_VEHICLES = {
    "REGULAR_VEHICLE", "LARGE_VEHICLE", "BUS", "BOX_TRUCK", "TRUCK", "VEHICULAR_TRAILER", "TRUCK_CAB",
    "SCHOOL_BUS", "ARTICULATED_BUS", "RAILED_VEHICLE",
}  # fmt: skip


def _yaw(q: np.ndarray) -> np.ndarray:
    qw, qx, qy, qz = q.T
    return np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))


def sensor_log_vehicles(log_dir: Path, prediction_indices=(20, 50, 80, 100)) -> list[VehicleState]:
    """Vehicles (and the ego vehicle, track_id ``AV@<index>``) at several prediction times of a sensor log,
    in the city frame: cuboid pose (ego frame) composed with the ego pose of the same timestamp."""
    ann = pd.read_feather(next(log_dir.glob("annotations*.feather")))
    ego = pd.read_feather(log_dir / "city_SE3_egovehicle.feather").set_index("timestamp_ns")
    stamps = np.sort(ann.timestamp_ns.unique())
    ego = ego.loc[stamps]
    ego_xy = ego[["tx_m", "ty_m"]].to_numpy()
    ego_yaw = _yaw(ego[["qw", "qx", "qy", "qz"]].to_numpy())
    step = {t: i for i, t in enumerate(stamps)}
    ann = ann[ann.category.isin(SENSOR_VEHICLES)].copy()
    i = ann.timestamp_ns.map(step).to_numpy()
    c, s = np.cos(ego_yaw[i]), np.sin(ego_yaw[i])
    x, y = ann.tx_m.to_numpy(), ann.ty_m.to_numpy()
    ann["cx"], ann["cy"] = c * x - s * y + ego_xy[i, 0], s * x + c * y + ego_xy[i, 1]
    ann["cyaw"] = _yaw(ann[["qw", "qx", "qy", "qz"]].to_numpy()) + ego_yaw[i]
    ann["step"] = i
    out = []
    for k in prediction_indices:
        steps = k + WAYPOINT_STRIDE * np.arange(T)
        if k - WAYPOINT_STRIDE < 0:
            continue
        for track, g in ann.groupby("track_uuid"):
            g = g.set_index("step")
            if k not in g.index or (k - WAYPOINT_STRIDE) not in g.index:
                continue
            now, before = g.loc[k], g.loc[k - WAYPOINT_STRIDE]
            future = np.full((T, 2), np.nan)
            present = np.isin(steps, g.index)
            future[present] = g.loc[steps[present], ["cx", "cy"]].to_numpy()
            speed = float(np.hypot(now.cx - before.cx, now.cy - before.cy) / (WAYPOINT_STRIDE * 0.1))
            out.append(
                VehicleState(
                    f"{track}@{k}",
                    np.array([now.cx, now.cy]),
                    float(now.cyaw),
                    speed,
                    future,
                    float(now.length_m),
                    float(now.width_m),
                )
            )
        ego_future = np.full((T, 2), np.nan)
        inside = steps < len(stamps)
        ego_future[inside] = ego_xy[steps[inside]]
        v = np.linalg.norm(ego_xy[k] - ego_xy[k - WAYPOINT_STRIDE]) / (WAYPOINT_STRIDE * 0.1)
        out.append(VehicleState(f"AV@{k}", ego_xy[k].copy(), float(ego_yaw[k]), float(v), ego_future))
    return out
