"""Shared by the map-prior benchmarks: the AV2 samples' vehicles (through the tests' minimal track reader) and
their real prior masks."""

from __future__ import annotations

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO))

from av2_tracks import scenario_files, sensor_log_vehicles, vehicles_at_prediction_time  # noqa: E402

from rl_prior.maps.av2_map import load_av2_map  # noqa: E402
from rl_prior.paths import av2_root  # noqa: E402


def av2_scenes(root: Path | None = None):
    """(name, lane graph, vehicles) per AV2 sample with tracks; the SDV's track id starts with ``AV``."""
    root = root or av2_root()
    if not (root / "forecasting").is_dir():
        raise SystemExit(f"AV2 samples not found at {root} (set RL_PRIOR_DATA_ROOT)")
    out = []
    for d in sorted((root / "forecasting").iterdir()):
        parquet, archive = scenario_files(d)
        out.append((d.name, load_av2_map(archive), vehicles_at_prediction_time(parquet)))
    for d in sorted((root / "sensor_logs").iterdir()):
        out.append(
            (d.name, load_av2_map(next((d / "map").glob("log_map_archive_*.json"))), sensor_log_vehicles(d))
        )
    return out


def prediction_time(track_id: str) -> str:
    """Sensor-log states are ``<track>@<step>`` (several prediction times per log); forecasting has one."""
    return track_id.rsplit("@", 1)[1] if "@" in track_id else ""


def sdv_by_time(vehicles) -> dict:
    """Prediction time -> the SDV's state at it."""
    return {prediction_time(v.track_id): v for v in vehicles if v.track_id.startswith("AV")}
