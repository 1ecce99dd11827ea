"""WOMD ``map_features`` -> ``LaneGraph``: lanes, markings, neighbours, crosswalks, road edges, stop signs, and
the traffic signals the ``dynamic_map_states`` refer to.

WOMD maps a lane by its centerline only (points about 0.5 m apart). Its surface is the centerline offset to
each side by a half width: half the distance to the neighbour's centerline on that side, else the distance
to the road line or road edge the lane's ``left_boundaries`` / ``right_boundaries`` name there, else
``DEFAULT_HALF_WIDTH_M`` (intersection lanes have neither); each the median over three points of the
stretch (its ends and middle), clipped to ``HALF_WIDTH_RANGE_M`` (a road edge past a shoulder or a parking
strip is farther than the lane's edge).

A side's marking is the road-line type covering the longest stretch of that side (``ROAD_LINE_MARKS``; a
stretch bounded by a road edge or by no boundary is unpainted, ``NONE``). Of several neighbours on one side
the one adjacent over the longest stretch is kept (``LaneSegment`` holds one per side); WOMD lists only
same-direction neighbours. Entry / exit lanes are the predecessors / successors; references to features not
in the map, and lanes with fewer than two distinct points, are dropped and counted (``WomdMapCounts``).

Signals: WOMD gives a state per *lane* and step, with the lane's stop point. Each such lane is a
``TrafficSignal`` (id = the lane's id) governing the lanes past its stop point: the lane itself when the stop
point lies in its first half (WOMD's usual case: the signal controls the lane that starts at the stop line
and crosses the intersection), else its exit lanes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import shapely

from rl_prior.data.womd import schema
from rl_prior.maps.av2_map import MapFormatError
from rl_prior.maps.lane_graph import LaneGraph, LaneSegment, LaneType, MarkType, StopSign, TrafficSignal

DEFAULT_HALF_WIDTH_M = 1.8  # a 3.6 m lane, the US standard width
HALF_WIDTH_RANGE_M = (1.2, 2.5)

# WOMD RoadLine.RoadLineType -> the marking the solid-line rule reads. A passing double yellow is one solid
# and one broken line, but WOMD does not record which side is broken: UNKNOWN (the rules config decides).
ROAD_LINE_MARKS: dict[int, MarkType] = {
    0: MarkType.UNKNOWN,  # TYPE_UNKNOWN
    1: MarkType.DASHED_WHITE,  # TYPE_BROKEN_SINGLE_WHITE
    2: MarkType.SOLID_WHITE,  # TYPE_SOLID_SINGLE_WHITE
    3: MarkType.DOUBLE_SOLID_WHITE,  # TYPE_SOLID_DOUBLE_WHITE
    4: MarkType.DASHED_YELLOW,  # TYPE_BROKEN_SINGLE_YELLOW
    5: MarkType.DOUBLE_DASH_YELLOW,  # TYPE_BROKEN_DOUBLE_YELLOW
    6: MarkType.SOLID_YELLOW,  # TYPE_SOLID_SINGLE_YELLOW
    7: MarkType.DOUBLE_SOLID_YELLOW,  # TYPE_SOLID_DOUBLE_YELLOW
    8: MarkType.UNKNOWN,  # TYPE_PASSING_DOUBLE_YELLOW
}
LANE_TYPES: dict[int, LaneType] = {
    schema.LANE_TYPE_UNDEFINED: LaneType.VEHICLE,
    schema.LANE_TYPE_FREEWAY: LaneType.VEHICLE,
    schema.LANE_TYPE_SURFACE_STREET: LaneType.VEHICLE,
    schema.LANE_TYPE_BIKE_LANE: LaneType.BIKE,
}


@dataclass
class WomdMapCounts:
    """What the map conversion dropped (counted, so a data report can say so)."""

    degenerate_lanes: int = 0  # lanes with fewer than two distinct points
    dropped_references: int = 0  # entry / exit / neighbour / stop-sign references to features not in the map
    unmapped_signal_lanes: int = 0  # signal states for lanes not in the map


def points(polyline: Iterable) -> np.ndarray:
    """``MapPoint``s -> ``[N, 2]`` float64 (x, y; z is dropped: the project works in the ground plane)."""
    return np.array([(p.x, p.y) for p in polyline], dtype=np.float64).reshape(-1, 2)


def _distinct(line: np.ndarray) -> np.ndarray:
    step = np.diff(line, axis=0)
    keep = np.concatenate([[True], (step * step).sum(-1) > 1e-12])
    return line if keep.all() else line[keep]


def _offsets(lines: list[np.ndarray], half: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each polyline shifted ``half[i, 0]`` metres to its left and ``half[i, 1]`` to its right, along vertex
    normals (the sum of the adjacent segments' directions); all lines in one vectorised pass."""
    allp = np.concatenate(lines)
    n = np.array([len(line) for line in lines])
    ends = np.cumsum(n)
    lane = np.repeat(np.arange(len(lines)), n)
    d = np.diff(allp, axis=0)
    d[ends[:-1] - 1] = 0.0  # the step from one line's last point to the next line's first is no segment
    tangent = np.zeros_like(allp)
    tangent[:-1] += d
    tangent[1:] += d
    tangent /= np.maximum(np.sqrt((tangent * tangent).sum(-1, keepdims=True)), 1e-12)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], -1)
    left = allp + half[lane, 0:1] * normal
    right = allp - half[lane, 1:2] * normal
    cuts = ends[:-1]
    return list(zip(np.split(left, cuts), np.split(right, cuts), strict=True))


def _arc(line: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=-1))])


def _project_arc(line: np.ndarray, point: np.ndarray) -> float:
    """Arc position of the point of ``line`` closest to ``point``."""
    a, b = line[:-1], line[1:]
    ab = b - a
    denom = np.maximum((ab * ab).sum(-1), 1e-12)
    t = np.clip(((point - a) * ab).sum(-1) / denom, 0.0, 1.0)
    k = int(np.argmin(np.linalg.norm(a + t[:, None] * ab - point, axis=-1)))
    return float(_arc(line)[k] + t[k] * np.sqrt(denom[k]))


def _span(start: int, end: int) -> int:
    return max(0, end - start)


def _stretch(line: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """Three points of ``line[lo..hi]`` (its ends and middle): where a side's width is measured."""
    n = len(line) - 1
    lo, hi = min(max(lo, 0), n), min(max(hi, 0), n)
    return line[[lo, (lo + hi) // 2, hi]]


def _side(
    line: np.ndarray,
    boundaries: Sequence,
    neighbors: Sequence,
    lines: dict[int, tuple[int, shapely.LineString]],
    edges: dict[int, shapely.LineString],
    centerline_geom: Callable[[int], shapely.LineString],
    known: set[int],
    counts: WomdMapCounts,
) -> tuple[MarkType, int | None, tuple[np.ndarray, shapely.Geometry, float] | None]:
    """One side of a lane: ``(marking, neighbour id or None, width query)`` (rules in the module docstring);
    the query ``(three points, geometry, scale)`` says: half width = scale * median distance of the points to
    the geometry (None: ``DEFAULT_HALF_WIDTH_M``)."""
    marks: dict[MarkType, int] = {}
    widest = (0, None, 0, 0)  # span, boundary geometry, first and last index of the longest boundary stretch
    for b in boundaries:
        lo, hi = b.lane_start_index, b.lane_end_index
        span = _span(lo, hi) + 1
        fid = b.boundary_feature_id
        if fid in lines:
            mark, geom = ROAD_LINE_MARKS.get(lines[fid][0], MarkType.UNKNOWN), lines[fid][1]
        elif fid in edges:
            mark, geom = MarkType.NONE, edges[fid]
        else:
            counts.dropped_references += 1
            continue
        marks[mark] = marks.get(mark, 0) + span
        if span > widest[0]:
            widest = (span, geom, lo, hi)
    best, neighbor, nb_lo, nb_hi = 0, None, 0, 0
    for nb in neighbors:
        if nb.feature_id not in known:
            counts.dropped_references += 1
            continue
        span = _span(nb.self_start_index, nb.self_end_index) + 1
        if span > best:
            best, neighbor, nb_lo, nb_hi = span, int(nb.feature_id), nb.self_start_index, nb.self_end_index
    mark = max(marks, key=marks.get) if marks else MarkType.NONE
    if neighbor is not None:  # the lane spacing is the most direct measure of the width
        return mark, neighbor, (_stretch(line, nb_lo, nb_hi), centerline_geom(neighbor), 0.5)
    if widest[1] is not None:
        return mark, neighbor, (_stretch(line, widest[2], widest[3]), widest[1], 1.0)
    return mark, neighbor, None


def _half_widths(queries: list) -> np.ndarray:
    """The width queries of ``_side`` answered in one vectorised distance call: ``[Q]`` metres, clipped."""
    out = np.full(len(queries), DEFAULT_HALF_WIDTH_M)
    asked = [i for i, q in enumerate(queries) if q is not None]
    if asked:
        pts = shapely.points(np.concatenate([queries[i][0] for i in asked]))
        geoms = np.repeat(np.array([queries[i][1] for i in asked], dtype=object), 3)
        d = np.median(shapely.distance(pts, geoms).reshape(-1, 3), axis=1)
        out[asked] = d * np.array([queries[i][2] for i in asked])
    return np.clip(out, *HALF_WIDTH_RANGE_M)


def womd_lane_graph(
    where: str, features: Sequence, signal_lanes: dict[int, np.ndarray] | None = None
) -> tuple[LaneGraph, WomdMapCounts]:
    """The ``LaneGraph`` of a scenario's ``map_features``.

    Args:
        where: the file and record, for error messages.
        features: the ``MapFeature`` messages.
        signal_lanes: lane id -> stop point ``[2]`` of every lane with signal states (see the module doc).

    Raises:
        MapFormatError: naming ``where`` and the feature (non-finite coordinates, a polygon of < 3 points).
    """
    counts = WomdMapCounts()
    lanes, lines, edges = {}, {}, {}
    crosswalks, stop_signs = [], []
    for f in features:
        kind = f.WhichOneof("feature_data")
        fid = int(f.id)
        if kind == "lane":
            lanes[fid] = f.lane
        elif kind == "road_line":
            lines[fid] = (f.road_line.type, f.road_line.polyline)
        elif kind == "road_edge":
            edges[fid] = f.road_edge.polyline
        elif kind == "crosswalk":
            polygon = points(f.crosswalk.polygon)
            if len(polygon) < 3 or not np.isfinite(polygon).all():
                raise MapFormatError(f"{where}: crosswalk {fid}: {len(polygon)} points or non-finite coordinates")
            crosswalks.append(polygon)
        elif kind == "stop_sign":
            stop_signs.append(f.stop_sign)
    centerlines: dict[int, np.ndarray] = {}
    for fid, lane in lanes.items():
        line = points(lane.polyline)
        if not np.isfinite(line).all():
            raise MapFormatError(f"{where}: lane {fid}: non-finite coordinates")
        line = _distinct(line)
        if len(line) < 2:
            counts.degenerate_lanes += 1
            continue
        centerlines[fid] = line
    line_geoms = {}
    for fid, (kind, poly) in lines.items():
        pts = points(poly)
        if len(pts) >= 2 and np.isfinite(pts).all():
            line_geoms[fid] = (kind, shapely.LineString(pts))
    edge_geoms = {}
    road_edges = []
    for fid, poly in edges.items():
        pts = points(poly)
        if len(pts) >= 2 and np.isfinite(pts).all():
            edge_geoms[fid] = shapely.LineString(pts)
            road_edges.append(pts)
    known = set(centerlines)
    geoms: dict[int, shapely.LineString] = {}

    def centerline_geom(lane: int) -> shapely.LineString:
        if lane not in geoms:
            geoms[lane] = shapely.LineString(centerlines[lane])
        return geoms[lane]

    sides = []
    for fid, line in centerlines.items():
        lane = lanes[fid]
        # boundary indices address the raw polyline; after dropping repeated points (rare) they are clipped
        for boundaries, neighbors in (
            (lane.left_boundaries, lane.left_neighbors),
            (lane.right_boundaries, lane.right_neighbors),
        ):
            sides.append(_side(line, boundaries, neighbors, line_geoms, edge_geoms, centerline_geom, known, counts))
    half = _half_widths([q for _, _, q in sides]).reshape(-1, 2)
    surfaces = _offsets(list(centerlines.values()), half)
    segments: dict[int, LaneSegment] = {}
    for k, (fid, line) in enumerate(centerlines.items()):
        lane = lanes[fid]
        (left_mark, left_nb, _), (right_mark, right_nb, _) = sides[2 * k], sides[2 * k + 1]
        left, right = surfaces[k]
        succ = tuple(int(i) for i in lane.exit_lanes if i in known)
        pred = tuple(int(i) for i in lane.entry_lanes if i in known)
        counts.dropped_references += len(lane.exit_lanes) + len(lane.entry_lanes) - len(succ) - len(pred)
        segments[fid] = LaneSegment(
            id=fid,
            centerline=line,
            left_boundary=left,
            right_boundary=right,
            lane_type=LANE_TYPES.get(lane.type, LaneType.VEHICLE),
            is_intersection=bool(lane.interpolating) or not (lane.left_boundaries or lane.right_boundaries),
            left_mark=left_mark,
            right_mark=right_mark,
            successors=succ,
            predecessors=pred,
            left_neighbor=left_nb,
            right_neighbor=right_nb,
        )
    signs = []
    for sign in stop_signs:
        governed = tuple(int(i) for i in sign.lane if i in known)
        counts.dropped_references += len(sign.lane) - len(governed)
        signs.append(StopSign(np.array([sign.position.x, sign.position.y]), governed))
    signals = {}
    for lane_id, stop in (signal_lanes or {}).items():
        if lane_id not in segments:
            counts.unmapped_signal_lanes += 1
            continue
        seg = segments[lane_id]
        past_stop = _project_arc(seg.centerline, stop) > 0.5 * seg.length
        governed = seg.successors if past_stop else (lane_id,)
        signals[lane_id] = TrafficSignal(lane_id, governed)
    graph = LaneGraph(
        segments=segments, signals=signals, crosswalks=crosswalks, road_edges=road_edges, stop_signs=signs
    )
    return graph, counts
