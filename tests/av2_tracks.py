"""A deliberately minimal reader of AV2 forecasting tracks for the map-prior tests and benchmarks: the
vehicles' states at the prediction time and their logged future. Not a scenario reader (that is
``rl_prior.data``): no validation beyond what these checks need. AV2 forecasting has no box sizes; a
4.5 m x 2.0 m car box is assumed.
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
