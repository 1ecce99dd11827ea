"""Shared by the map-prior benchmarks: the AV2 samples' vehicles (read by the library's AV2 readers, shaped as
in the tests) and their real prior masks."""

from __future__ import annotations

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO))

from av2_tracks import av2_samples  # noqa: E402

from rl_prior.paths import av2_root  # noqa: E402


def av2_scenes(root: Path | None = None):
    """(name, lane graph, vehicles) per AV2 sample with tracks; the SDV's track id starts with ``AV``."""
    root = root or av2_root()
    if not (root / "forecasting").is_dir():
        raise SystemExit(f"AV2 samples not found at {root} (set RL_PRIOR_DATA_ROOT)")
    return av2_samples(root)


def prediction_time(track_id: str) -> str:
    """Sensor-log states are ``<track>@<step>`` (several prediction times per log); forecasting has one."""
    return track_id.rsplit("@", 1)[1] if "@" in track_id else ""


def sdv_by_time(vehicles) -> dict:
    """Prediction time -> the SDV's state at it."""
    return {prediction_time(v.track_id): v for v in vehicles if v.track_id.startswith("AV")}
