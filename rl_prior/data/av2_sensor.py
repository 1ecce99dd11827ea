"""Argoverse 2 sensor-dataset logs: cuboid tracks in the ego frame + ego poses -> city-frame tracks at 10 Hz.

A log folder holds ``annotations.feather`` (or ``annotations_with_ego.feather``, the same columns plus
``EGO_VEHICLE`` rows at the origin), ``city_SE3_egovehicle.feather`` (ego poses in the city frame, at a higher
rate than the annotations) and ``map/log_map_archive_*.json``. A cuboid's city pose is the ego pose at the
same timestamp composed with the cuboid pose: ``p_city = R_ego p_ego + t_ego``, ``R_city = R_ego R_cuboid``.
The ego itself is the SDV; its track is the ego poses at the annotation timestamps. Velocities are finite
differences of city positions (the annotations carry none).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.feather as feather

from rl_prior.data.av2_layout import SPLITS, item_folders
from rl_prior.data.scenario import ActorType, DataFormatError, Scenario
from rl_prior.data.validation import AV2_TOLERANCES, check_ids, check_tracks, check_unit_quaternions
from rl_prior.maps.av2_map import load_av2_map

EGO_TRACK_ID = "ego"
ANNOTATION_FILES = ("annotations.feather", "annotations_with_ego.feather")
POSE_FILE = "city_SE3_egovehicle.feather"
ANNOTATION_COLUMNS = ("timestamp_ns", "track_uuid", "category", "length_m", "width_m", "qw", "qx", "qy", "qz")
ANNOTATION_COLUMNS += ("tx_m", "ty_m", "tz_m")
POSE_COLUMNS = ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
SENSOR_DT = 0.1
LAYOUT = "<root>/<log id>/annotations.feather + city_SE3_egovehicle.feather + map/log_map_archive_*.json"
MAX_BOX_M = 30.0  # a cuboid side above this (the longest AV2 cuboids are ~12 m buses) is corruption

# The AV2 sensor dataset's annotation categories that are not moving actors (its 30-category taxonomy, av2-api
# ``CompetitionCategories``, less those in CATEGORIES; MOBILE_PEDESTRIAN_SIGN: an older name of the crossing
# sign); a category in neither is a damaged string, refused.
STATIC_CATEGORIES = frozenset(
    {
        "BOLLARD",
        "CONSTRUCTION_CONE",
        "CONSTRUCTION_BARREL",
        "STOP_SIGN",
        "SIGN",
        "MESSAGE_BOARD_TRAILER",
        "MOBILE_PEDESTRIAN_CROSSING_SIGN",
        "MOBILE_PEDESTRIAN_SIGN",
        "TRAFFIC_LIGHT_TRAILER",
        "RAILED_VEHICLE",
        "ANIMAL",
    }
)
TRACK_UUID = re.compile(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")  # AV2's track ids
CATEGORIES: dict[str, ActorType] = {
    "REGULAR_VEHICLE": ActorType.VEHICLE,
    "LARGE_VEHICLE": ActorType.VEHICLE,
    "BOX_TRUCK": ActorType.VEHICLE,
    "TRUCK": ActorType.VEHICLE,
    "TRUCK_CAB": ActorType.VEHICLE,
    "VEHICULAR_TRAILER": ActorType.VEHICLE,
    "SCHOOL_BUS": ActorType.BUS,
    "ARTICULATED_BUS": ActorType.BUS,
    "BUS": ActorType.BUS,
    "MOTORCYCLIST": ActorType.MOTORCYCLIST,
    "MOTORCYCLE": ActorType.MOTORCYCLIST,
    "BICYCLIST": ActorType.CYCLIST,
    "BICYCLE": ActorType.CYCLIST,
    "WHEELED_RIDER": ActorType.CYCLIST,
    "PEDESTRIAN": ActorType.PEDESTRIAN,
    "WHEELCHAIR": ActorType.PEDESTRIAN,
    "STROLLER": ActorType.PEDESTRIAN,
    "OFFICIAL_SIGNALER": ActorType.PEDESTRIAN,
    "DOG": ActorType.PEDESTRIAN,
    "WHEELED_DEVICE": ActorType.PEDESTRIAN,
}  # STATIC_CATEGORIES (bollards, cones, signs, ...) are STATIC


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[N, 4]`` as ``(qw, qx, qy, qz)`` -> rotation matrices ``[N, 3, 3]``. The readers have
    checked the norms (``check_unit_quaternions``); the division only removes rounding."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def yaw_of(rotation: np.ndarray) -> np.ndarray:
    """Heading (rotation about z) of rotation matrices ``[N, 3, 3]``: the planar angle of their x axis."""
    return np.arctan2(rotation[:, 1, 0], rotation[:, 0, 0])


def _read_feather(path: Path, columns: tuple[str, ...]) -> pd.DataFrame:
    if not path.is_file():
        raise DataFormatError(f"{path}: file not found")
    try:
        table = feather.read_table(path)
        # Arrow IPC carries no checksum: damaged string offsets read "fine" and abort the process (a C++
        # std::length_error) when converted; the full validation refuses them first
        table.validate(full=True)
    except (pa.ArrowException, OSError) as err:
        raise DataFormatError(f"{path}: unreadable or truncated feather file ({err})") from err
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise DataFormatError(f"{path}: missing columns {missing}")
    try:
        df = table.select(list(columns)).to_pandas()
    except (pa.ArrowException, ValueError) as err:  # ValueError: damaged pandas metadata (JSON)
        raise DataFormatError(f"{path}: damaged feather file ({type(err).__name__}: {err})") from err
    if df.empty:
        raise DataFormatError(f"{path}: no rows")
    numeric = [c for c in columns if c not in ("track_uuid", "category")]
    if not np.isfinite(df[numeric].to_numpy(np.float64)).all():
        raise DataFormatError(f"{path}: non-finite values")
    return df


def _finite_difference_velocity(positions: np.ndarray, valid: np.ndarray, dt: float) -> np.ndarray:
    """Backward differences ``(p[t] - p[t-1]) / dt`` where both steps are valid, the forward difference at a
    track's first step (and the first after a gap), 0 where undefined.

    Backward, not central: a sample's present velocity must not read the position 0.1 s after it (a central
    difference at ``t0`` does, and hands constant velocity and the forecaster a piece of the future); the
    forward difference at a first step reads the next one, which a sample needing 5 history steps never has
    as its present unless the track resumes there after a gap."""
    vel = np.zeros_like(positions)
    step = np.diff(positions, axis=1) / dt  # step[:, t]: from t to t + 1
    pair = valid[:, 1:] & valid[:, :-1]  # steps t and t + 1 both logged
    vel[:, 1:][pair] = step[pair]  # backward: step t + 1's velocity from step t
    first = pair.copy()
    first[:, 1:] &= ~pair[:, :-1]  # ... and step t has no logged predecessor: its forward difference
    vel[:, :-1][first] = step[first]
    return vel


def load_av2_sensor_log(directory: str | Path) -> Scenario:
    """One AV2 sensor log folder -> ``Scenario`` (source ``"av2_sensor"``, city frame, 10 Hz, ego = SDV).

    Raises:
        DataFormatError: naming the file for a missing/unreadable file, an annotation timestamp without an
            ego pose, or irregular annotation timing.
        MapFormatError: naming the map file, for a bad map archive.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise DataFormatError(f"{directory}: sensor log directory not found")
    ann_path = next((directory / f for f in ANNOTATION_FILES if (directory / f).is_file()), None)
    if ann_path is None:
        raise DataFormatError(f"{directory}: none of {ANNOTATION_FILES} found; expected layout {LAYOUT}")
    maps = sorted((directory / "map").glob("log_map_archive_*.json"))
    if len(maps) != 1:
        raise DataFormatError(f"{directory / 'map'}: expected one log_map_archive_*.json, found {len(maps)}")
    ann = _read_feather(ann_path, ANNOTATION_COLUMNS)
    ann = ann[ann["category"] != "EGO_VEHICLE"]
    pose_path = directory / POSE_FILE
    poses = _read_feather(pose_path, POSE_COLUMNS).drop_duplicates("timestamp_ns").set_index("timestamp_ns")

    check_unit_quaternions(str(ann_path), ann[["qw", "qx", "qy", "qz"]].to_numpy(), _row_names(ann))
    check_unit_quaternions(str(pose_path), poses[["qw", "qx", "qy", "qz"]].to_numpy(), _row_names(poses))
    box = ann[["length_m", "width_m"]].to_numpy(np.float64)
    if not ((box > 0) & (box <= MAX_BOX_M)).all():
        i = int(np.flatnonzero(~((box > 0) & (box <= MAX_BOX_M)).all(1))[0])
        raise DataFormatError(
            f"{ann_path}: {_row_names(ann)[i]}: box size {box[i].tolist()} m not in (0, {MAX_BOX_M:g}]"
        )
    stamps = np.unique(ann["timestamp_ns"].to_numpy(np.int64))
    missing = np.setdiff1d(stamps, poses.index.to_numpy())
    if len(missing):
        raise DataFormatError(f"{pose_path}: no ego pose for {len(missing)} annotation timestamps (first {missing[0]})")
    step_f = (stamps - stamps[0]) / (SENSOR_DT * 1e9)
    steps = np.round(step_f).astype(np.int64)
    if np.abs(step_f - steps).max() > 0.25 or len(np.unique(steps)) != len(steps):
        raise DataFormatError(f"{ann_path}: annotation timestamps are not on a {1 / SENSOR_DT:.0f} Hz grid")
    num_steps = int(steps[-1]) + 1

    pose = poses.loc[stamps]
    r_ego = quaternion_to_rotation(pose[["qw", "qx", "qy", "qz"]].to_numpy())  # [S, 3, 3]
    t_ego = pose[["tx_m", "ty_m", "tz_m"]].to_numpy()  # [S, 3]
    stamp_row = np.searchsorted(stamps, ann["timestamp_ns"].to_numpy(np.int64))
    r_obj = quaternion_to_rotation(ann[["qw", "qx", "qy", "qz"]].to_numpy())
    p_obj = ann[["tx_m", "ty_m", "tz_m"]].to_numpy()
    p_city = np.einsum("nij,nj->ni", r_ego[stamp_row], p_obj) + t_ego[stamp_row]
    yaw_city = yaw_of(r_ego[stamp_row] @ r_obj)

    uuids, track_row = np.unique(ann["track_uuid"].to_numpy(str), return_inverse=True)
    check_ids(str(ann_path), "track", uuids.tolist())
    if bad := [u for u in uuids if not TRACK_UUID.fullmatch(u)]:
        raise DataFormatError(f"{ann_path}: track_uuid {bad[0]!r} is not a UUID; {len(bad)} such track(s)")
    if len(np.unique(track_row * num_steps + steps[stamp_row])) != len(ann):
        raise DataFormatError(f"{ann_path}: a track has two cuboids at the same timestamp")
    a = len(uuids) + 1  # the ego is the last row
    positions = np.zeros((a, num_steps, 2))
    headings = np.zeros((a, num_steps))
    valid = np.zeros((a, num_steps), dtype=bool)
    positions[track_row, steps[stamp_row]] = p_city[:, :2]
    headings[track_row, steps[stamp_row]] = yaw_city
    valid[track_row, steps[stamp_row]] = True
    positions[-1, steps] = t_ego[:, :2]
    headings[-1, steps] = yaw_of(r_ego)
    valid[-1, steps] = True

    grouped = ann.groupby(track_row)
    categories = grouped["category"].first().to_numpy(str)
    if unknown := sorted(set(ann["category"]) - CATEGORIES.keys() - STATIC_CATEGORIES):
        raise DataFormatError(f"{ann_path}: unknown categories {unknown} (not in the AV2 taxonomy)")
    actor_types = np.array([CATEGORIES.get(c, ActorType.STATIC) for c in categories] + [ActorType.VEHICLE], np.int8)
    check_tracks(
        str(ann_path),
        [str(u) for u in uuids] + [EGO_TRACK_ID],
        positions,
        headings,
        valid,
        SENSOR_DT,
        heading_steps=False,
        actor_types=actor_types,
        tolerances=AV2_TOLERANCES,
    )
    sizes = grouped[["length_m", "width_m"]].median().to_numpy(np.float64)
    box_sizes = np.concatenate([sizes, [[4.9, 2.0]]])  # the AV2 ego (a Ford Fusion-sized car)
    city = maps[0].stem.split("____")[-1].split("_")[0] if "____" in maps[0].stem else ""
    return Scenario(
        scenario_id=directory.name,
        source="av2_sensor",
        city=city,
        dt=SENSOR_DT,
        track_ids=[str(u) for u in uuids] + [EGO_TRACK_ID],
        actor_types=actor_types,
        positions=positions,
        headings=headings,
        velocities=_finite_difference_velocity(positions, valid, SENSOR_DT),
        box_sizes=box_sizes,
        valid=valid,
        sdv_index=a - 1,
        lane_graph=load_av2_map(maps[0]),
        path=str(directory),
    )


def _row_names(df: pd.DataFrame) -> list[str]:
    """``track <uuid> timestamp <ns>`` per row (the pose file has no track: ``ego``), for error messages."""
    stamps = df["timestamp_ns"] if "timestamp_ns" in df.columns else df.index
    tracks = df["track_uuid"] if "track_uuid" in df.columns else [EGO_TRACK_ID] * len(df)
    return [f"track {t!r} timestamp {int(s)}" for t, s in zip(tracks, stamps, strict=True)]


def find_av2_sensor_logs(root: str | Path) -> list[Path]:
    """Log folders under ``root`` (or ``root/sensor_logs``, or its ``train|val|test`` folders). Sorted.

    Every non-hidden subfolder is listed, annotated or not: one without annotations fails to load naming the
    expected layout, so the cache build counts and reports it. A root with no subfolder raises."""
    root = Path(root)
    if (root / "sensor_logs").is_dir():
        root = root / "sensor_logs"
    if not root.is_dir():
        raise DataFormatError(f"{root}: AV2 sensor-log root not found")
    parents = [root / s for s in SPLITS if (root / s).is_dir()] or [root]
    return item_folders(parents, root, "sensor-log", LAYOUT)


def input_files(directory: str | Path) -> list[Path]:
    """The files ``load_av2_sensor_log(directory)`` reads (those present), for the cache's content identity."""
    directory = Path(directory)
    named = [directory / f for f in (*ANNOTATION_FILES, POSE_FILE) if (directory / f).is_file()]
    return sorted([*named, *(directory / "map").glob("log_map_archive_*.json")])
