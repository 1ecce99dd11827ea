"""Argoverse 2 vector maps (``log_map_archive_*.json``) -> ``LaneGraph``.

References to lane segments outside the (cropped) archive are dropped on load: a successor that is not in
the map cannot be reached or drawn. Their count is kept in ``LaneGraph``-independent form by
``load_av2_map(..., return_dropped=True)`` for data reports.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rl_prior.maps.lane_graph import LaneGraph, LaneSegment, LaneType, MarkType
from rl_prior.maps.lane_index import resample_polyline

__all__ = ["MapFormatError", "load_av2_map", "midpoint_centerline"]


class MapFormatError(ValueError):
    """A map file is missing, unreadable or not in the Argoverse 2 schema; the message names the file."""


def _polyline(points: list[dict], where: str) -> np.ndarray:
    arr = np.array([[p["x"], p["y"]] for p in points], dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] < 2:
        raise ValueError(f"{where}: a polyline needs at least 2 points, got {len(points)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{where}: non-finite coordinates")
    return arr


def midpoint_centerline(left: np.ndarray, right: np.ndarray, n: int | None = None) -> np.ndarray:
    """The centerline of a lane whose archive omits it (older AV2 sensor-log maps): the mean of both
    boundaries resampled to the same arc-length parameter."""
    n = n or max(len(left), len(right), 10)
    return 0.5 * (resample_polyline(left, n) + resample_polyline(right, n))


def load_av2_map(path: str | Path, *, return_dropped: bool = False) -> LaneGraph | tuple[LaneGraph, int]:
    """Read an AV2 ``log_map_archive_*.json``.

    Raises:
        MapFormatError: naming the file and the problem (missing, not JSON, missing keys, bad geometry).
    """
    path = Path(path)
    if not path.is_file():
        raise MapFormatError(f"{path}: map file not found")
    try:
        raw = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise MapFormatError(f"{path}: not valid JSON ({err})") from err
    if not isinstance(raw, dict) or "lane_segments" not in raw:
        raise MapFormatError(f"{path}: no 'lane_segments' in the map archive")
    try:
        segments: dict[int, LaneSegment] = {}
        for key, s in raw["lane_segments"].items():
            where = f"lane segment {key}"
            left = _polyline(s["left_lane_boundary"], where + " left boundary")
            right = _polyline(s["right_lane_boundary"], where + " right boundary")
            centerline = (
                _polyline(s["centerline"], where + " centerline")
                if s.get("centerline")
                else midpoint_centerline(left, right)
            )
            segments[int(s["id"])] = LaneSegment(
                id=int(s["id"]),
                centerline=centerline,
                left_boundary=left,
                right_boundary=right,
                lane_type=LaneType(s["lane_type"]),
                is_intersection=bool(s["is_intersection"]),
                left_mark=MarkType.parse(s.get("left_lane_mark_type")),
                right_mark=MarkType.parse(s.get("right_lane_mark_type")),
                successors=tuple(int(i) for i in s.get("successors") or ()),
                predecessors=tuple(int(i) for i in s.get("predecessors") or ()),
                left_neighbor=None if s.get("left_neighbor_id") is None else int(s["left_neighbor_id"]),
                right_neighbor=None if s.get("right_neighbor_id") is None else int(s["right_neighbor_id"]),
            )
        crosswalks = [
            np.concatenate([_polyline(c["edge1"], "crosswalk"), _polyline(c["edge2"], "crosswalk")[::-1]])
            for c in raw.get("pedestrian_crossings", {}).values()
        ]
        drivable = [_polyline(d["area_boundary"], "drivable area") for d in raw.get("drivable_areas", {}).values()]
    except (KeyError, TypeError, ValueError) as err:
        raise MapFormatError(f"{path}: malformed map archive ({type(err).__name__}: {err})") from err

    dropped = 0
    known = segments.keys()
    for seg_id, seg in list(segments.items()):
        succ = tuple(i for i in seg.successors if i in known)
        pred = tuple(i for i in seg.predecessors if i in known)
        left = seg.left_neighbor if seg.left_neighbor in known else None
        right = seg.right_neighbor if seg.right_neighbor in known else None
        n_refs = (
            len(seg.successors)
            + len(seg.predecessors)
            + (seg.left_neighbor is not None)
            + (seg.right_neighbor is not None)
        )
        dropped += n_refs - (len(succ) + len(pred) + (left is not None) + (right is not None))
        segments[seg_id] = LaneSegment(
            **{
                **seg.__dict__,
                "successors": succ,
                "predecessors": pred,
                "left_neighbor": left,
                "right_neighbor": right,
            }
        )
    graph = LaneGraph(segments=segments, crosswalks=crosswalks, drivable_areas=drivable)
    return (graph, dropped) if return_dropped else graph
