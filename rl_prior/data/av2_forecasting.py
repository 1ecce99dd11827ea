"""Argoverse 2 motion forecasting: ``<id>/scenario_<id>.parquet`` + ``<id>/log_map_archive_<id>.json``.

Works on the samples under the data root and on a full download laid out as ``train|val|test/<id>/``.
Tracks are 10 Hz over 110 steps (0-49 observed); test-split scenarios hold only the 50 observed steps and are
kept with ``split="test"`` (future not valid): usable for inference, skipped and counted for training.
AV2 forecasting logs no box sizes: ``DEFAULT_BOX_SIZE`` of the track's type is used.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rl_prior.data.av2_layout import SPLITS, item_folders
from rl_prior.data.scenario import DEFAULT_BOX_SIZE, ActorType, DataFormatError, Scenario
from rl_prior.data.validation import AV2_TOLERANCES, check_decoding_artifacts, check_ids, check_tracks
from rl_prior.maps.av2_map import load_av2_map

AV2_DT = 0.1
AV2_OBSERVED_STEPS = 50
SDV_TRACK_ID = "AV"
LAYOUT = "<root>/<scenario id>/scenario_<id>.parquet (+ log_map_archive_<id>.json), or <root>/train|val|test/<id>/"

OBJECT_TYPES: dict[str, ActorType] = {
    "vehicle": ActorType.VEHICLE,
    "bus": ActorType.BUS,
    "motorcyclist": ActorType.MOTORCYCLIST,
    "cyclist": ActorType.CYCLIST,
    "riderless_bicycle": ActorType.STATIC,
    "pedestrian": ActorType.PEDESTRIAN,
    "static": ActorType.STATIC,
    "background": ActorType.UNKNOWN,
    "construction": ActorType.STATIC,
    "unknown": ActorType.UNKNOWN,
}
REQUIRED_COLUMNS = (
    "track_id",
    "object_type",
    "timestep",
    "position_x",
    "position_y",
    "heading",
    "velocity_x",
    "velocity_y",
    "scenario_id",
    "focal_track_id",
    "city",
)


def scenario_files(directory: str | Path) -> tuple[Path, Path]:
    """The ``(tracks parquet, map json)`` of one scenario directory; an error names what is missing."""
    directory = Path(directory)
    if not directory.is_dir():
        raise DataFormatError(f"{directory}: scenario directory not found")
    sid = directory.name
    parquet = directory / f"scenario_{sid}.parquet"
    archive = directory / f"log_map_archive_{sid}.json"
    if not parquet.is_file():
        found = sorted(directory.glob("scenario_*.parquet"))
        if len(found) != 1:
            nested = any(directory.glob("*/scenario_*.parquet"))
            hint = " (its subfolders hold scenarios: an extra folder level?)" if nested else ""
            raise DataFormatError(f"{parquet}: tracks file not found{hint}; expected layout {LAYOUT}")
        parquet = found[0]
        archive = directory / f"log_map_archive_{parquet.stem.removeprefix('scenario_')}.json"
    if not archive.is_file():
        raise DataFormatError(f"{archive}: map archive not found")
    return parquet, archive


def _read_tracks(parquet: Path) -> dict[str, np.ndarray]:
    """The needed columns as numpy arrays (straight from Arrow: no DataFrame on the hot path)."""
    try:
        table = pq.read_table(parquet)
        table.validate(full=True)  # damaged offsets or UTF-8: refused here rather than crash a conversion
    except (pa.ArrowException, OSError) as err:
        raise DataFormatError(f"{parquet}: unreadable or truncated parquet ({err})") from err
    missing = [c for c in REQUIRED_COLUMNS if c not in table.column_names]
    if missing:
        raise DataFormatError(f"{parquet}: missing columns {missing}")
    if table.num_rows == 0:
        raise DataFormatError(f"{parquet}: no track rows")
    names = [*REQUIRED_COLUMNS, *(c for c in ("num_timestamps",) if c in table.column_names)]
    return {c: table.column(c).to_numpy() for c in names}


@dataclass(frozen=True)
class ForecastingTracks:
    """The tracks of one scenario parquet, checked (``check_tracks``), before the map is attached."""

    scenario_id: str
    city: str
    focal_track_id: str
    track_ids: list[str]
    actor_types: np.ndarray  # [A] int8 ActorType
    positions: np.ndarray  # [A, T, 2]
    headings: np.ndarray  # [A, T]
    velocities: np.ndarray  # [A, T, 2]
    valid: np.ndarray  # [A, T]
    max_step: int  # the last logged timestep (below AV2_OBSERVED_STEPS: the test split)


def read_tracks(parquet: str | Path) -> ForecastingTracks:
    """The tracks of a ``scenario_<id>.parquet``, laid out ``[track, timestep]`` and checked for plausibility.

    Raises:
        DataFormatError: naming the file (and the track and step where one is implausible).
    """
    parquet = Path(parquet)
    col = _read_tracks(parquet)
    for name in ("scenario_id", "city", "focal_track_id"):
        if len(set(col[name])) != 1:
            raise DataFormatError(f"{parquet}: column {name} is not constant within the scenario")
        check_ids(str(parquet), name, [str(col[name][0])])
    scenario_id, focal = str(col["scenario_id"][0]), str(col["focal_track_id"][0])
    if parquet.stem.startswith("scenario_") and scenario_id != parquet.stem.removeprefix("scenario_"):
        raise DataFormatError(f"{parquet}: scenario_id {scenario_id!r} is not the file's")
    values = np.stack(
        [col[c].astype(np.float64) for c in ("position_x", "position_y", "heading", "velocity_x", "velocity_y")],
        1,
    )
    if not np.isfinite(values).all():
        raise DataFormatError(f"{parquet}: non-finite positions, headings or velocities")
    timestep = col["timestep"].astype(np.int64)
    max_step = int(timestep.max())
    num_steps = int(col["num_timestamps"][0]) if "num_timestamps" in col else max_step + 1
    if timestep.min() < 0 or max_step >= num_steps:
        raise DataFormatError(f"{parquet}: timesteps span {timestep.min()}..{max_step}, expected 0..{num_steps - 1}")
    track_ids, first_row, track_row = np.unique(col["track_id"].astype(str), return_index=True, return_inverse=True)
    if len(np.unique(track_row * num_steps + timestep)) != len(timestep):
        raise DataFormatError(f"{parquet}: a track has two rows for the same timestep")
    if SDV_TRACK_ID not in track_ids:
        raise DataFormatError(f"{parquet}: no SDV track (track_id == {SDV_TRACK_ID!r})")
    if focal not in track_ids:
        raise DataFormatError(f"{parquet}: the focal track {focal!r} is not among the tracks")

    a = len(track_ids)
    positions = np.zeros((a, num_steps, 2))
    headings = np.zeros((a, num_steps))
    velocities = np.zeros((a, num_steps, 2))
    valid = np.zeros((a, num_steps), dtype=bool)
    positions[track_row, timestep] = values[:, 0:2]
    headings[track_row, timestep] = values[:, 2]
    velocities[track_row, timestep] = values[:, 3:5]
    valid[track_row, timestep] = True

    type_names = col["object_type"].astype(str)[first_row]
    unknown = sorted(set(type_names) - OBJECT_TYPES.keys())
    if unknown:
        raise DataFormatError(f"{parquet}: unknown object_type values {unknown}")
    actor_types = np.array([OBJECT_TYPES[n] for n in type_names], dtype=np.int8)
    track_list = [str(t) for t in track_ids]
    check_tracks(
        str(parquet),
        track_list,
        positions,
        headings,
        valid,
        AV2_DT,
        velocities,
        actor_types=actor_types,
        tolerances=AV2_TOLERANCES,
    )
    check_decoding_artifacts(str(parquet), track_list, positions, headings, velocities, valid)
    return ForecastingTracks(
        scenario_id=scenario_id,
        city=str(col["city"][0]),
        focal_track_id=focal,
        track_ids=track_list,
        actor_types=actor_types,
        positions=positions,
        headings=headings,
        velocities=velocities,
        valid=valid,
        max_step=max_step,
    )


def load_av2_forecasting(directory: str | Path, split: str | None = None) -> Scenario:
    """One AV2 forecasting scenario directory -> ``Scenario`` (source ``"av2_forecasting"``).

    Args:
        directory: the ``<id>/`` folder with ``scenario_<id>.parquet`` and ``log_map_archive_<id>.json``.
        split: ``train|val|test``; default: the parent folder's name when it is one, else ``"test"`` when no
            step after the observed 5 s is present, else ``""``.

    Raises:
        DataFormatError: naming the file, for missing/unreadable files and inconsistent tracks.
        MapFormatError: naming the map file, for a bad map archive.
    """
    directory = Path(directory)
    parquet, archive = scenario_files(directory)
    tracks = read_tracks(parquet)
    if split is None:
        parent = directory.parent.name
        split = parent if parent in SPLITS else ("test" if tracks.max_step < AV2_OBSERVED_STEPS else "")
    track_list, focal = tracks.track_ids, tracks.focal_track_id
    box_sizes = np.array([DEFAULT_BOX_SIZE[ActorType(t)] for t in tracks.actor_types], dtype=np.float64)
    return Scenario(
        scenario_id=tracks.scenario_id,
        source="av2_forecasting",
        city=tracks.city,
        dt=AV2_DT,
        track_ids=track_list,
        actor_types=tracks.actor_types,
        positions=tracks.positions,
        headings=tracks.headings,
        velocities=tracks.velocities,
        box_sizes=box_sizes,
        valid=tracks.valid,
        sdv_index=track_list.index(SDV_TRACK_ID),
        lane_graph=load_av2_map(archive),
        observed_steps=min(AV2_OBSERVED_STEPS, tracks.valid.shape[1]),
        split=split,
        focal_index=track_list.index(focal),
        path=str(directory),
    )


def find_av2_forecasting(root: str | Path, splits: tuple[str, ...] = SPLITS) -> list[Path]:
    """Scenario directories under ``root``: ``root/<split>/<id>/`` for a full download (only ``splits``),
    else ``root/<id>/`` or ``root/forecasting/<id>/`` (the samples). Sorted, so the order is stable.

    Every non-hidden subfolder is listed, with or without its parquet: one that is not a scenario fails to
    load naming the file and the expected layout, so the cache build counts and reports it instead of it
    vanishing. A root with no subfolder at all raises, naming the root and the layout."""
    root = Path(root)
    if (root / "forecasting").is_dir() and not any((root / s).is_dir() for s in SPLITS):
        root = root / "forecasting"
    if not root.is_dir():
        raise DataFormatError(f"{root}: AV2 forecasting root not found")
    unknown = [s for s in splits if s not in SPLITS]
    if unknown:
        raise DataFormatError(f"{root}: unknown AV2 split(s) {unknown}; the official ones are {SPLITS}")
    parents = [root]
    if any((root / s).is_dir() for s in SPLITS):  # a full download: only the asked splits
        parents = [root / s for s in splits if (root / s).is_dir()]
        if not parents:
            present = [s for s in SPLITS if (root / s).is_dir()]
            raise DataFormatError(f"{root}: none of the splits {list(splits)} present (found {present})")
    return item_folders(parents, root, "scenario", LAYOUT)


def input_files(directory: str | Path) -> list[Path]:
    """The files ``load_av2_forecasting(directory)`` reads (those present), for the cache's content identity."""
    directory = Path(directory)
    return sorted([*directory.glob("scenario_*.parquet"), *directory.glob("log_map_archive_*.json")])
