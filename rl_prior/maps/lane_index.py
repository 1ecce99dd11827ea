"""Geometry of a lane graph prepared once for spatial queries: shapely lane polygons in an STRtree, resampled
centerlines with their headings and arc lengths. Built lazily by ``LaneGraph.index``; treat the graph as
immutable after the first query.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import TYPE_CHECKING, TypeVar

import numpy as np
import shapely
from shapely import STRtree

if TYPE_CHECKING:
    from collections.abc import Sequence

    from rl_prior.maps.lane_graph import LaneGraph, LaneSegment

T = TypeVar("T")


def lane_polygon(left: np.ndarray, right: np.ndarray) -> shapely.Geometry:
    """The lane surface as a valid shapely geometry.

    The ring is the left boundary then the right boundary walked backwards; real boundaries sometimes make it
    self-intersect (a bow-tie at a tapering end), which ``make_valid`` splits into valid parts without losing
    area. Raises ``ValueError`` if the result has no area.
    """
    ring = np.concatenate([left, right[::-1]], axis=0)
    poly = shapely.Polygon(ring)
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
        # make_valid may return a collection with stray lines; keep the areal parts.
        parts = [g for g in getattr(poly, "geoms", [poly]) if g.area > 0]
        poly = shapely.union_all(parts) if parts else shapely.Polygon()
    if poly.is_empty or poly.area <= 0:
        raise ValueError("lane polygon has no area")
    return poly


def resample_polyline(line: np.ndarray, n: int) -> np.ndarray:
    """``n`` points evenly spaced by arc length along ``line [N, 2]``."""
    seg = np.linalg.norm(np.diff(line, axis=0), axis=-1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(line[:1], n, axis=0)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, line[:, 0]), np.interp(t, s, line[:, 1])], axis=-1)


class LaneIndex:
    """Spatial queries over a graph's lane segments (world frame).

    Attributes:
        ids: lane ids, in the order of the arrays below.
        polygons: shapely lane polygons, ``polygons[i]`` for ``ids[i]``.
        tree: an STRtree over ``polygons``.
        centerlines: per lane, the centerline ``[N, 2]``.
        arc: per lane, cumulative arc length at each centerline vertex ``[N]``.
        length: ``[L]`` centerline lengths, metres; ``length_of``: lane id -> length.
        outlines: per lane, its surface ring ``[P, 2]`` (``LaneSegment.polygon``), for rasterising.

    ``remember`` keeps what callers derive from the (immutable) graph: the rule pruning that does not depend on
    signal states, the lanes and rasters seen from an actor pose (an actor's input raster and prior masks look
    at the same pose; a stopped actor keeps it over prediction times), ...
    """

    def __init__(self, graph: LaneGraph) -> None:
        self.ids: list[int] = list(graph.segments)
        self.position: dict[int, int] = {lane: i for i, lane in enumerate(self.ids)}
        self.polygons: list[shapely.Geometry] = []
        for lane in self.ids:
            seg = graph.segments[lane]
            try:
                self.polygons.append(lane_polygon(seg.left_boundary, seg.right_boundary))
            except ValueError as err:
                raise ValueError(f"lane segment {lane}: {err}") from err
        self.tree = STRtree(self.polygons)
        self.centerlines = [graph.segments[lane].centerline for lane in self.ids]
        self.arc = [
            np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=-1))]) for c in self.centerlines
        ]
        self.length = np.array([a[-1] for a in self.arc])
        self.length_of: dict[int, float] = dict(zip(self.ids, self.length.tolist(), strict=True))
        self.outlines = [graph.segments[lane].polygon for lane in self.ids]
        self._memo: dict[str, OrderedDict] = {}
        self.quads, self.quad_direction, self.quad_start = _direction_quads([graph.segments[lane] for lane in self.ids])

    def remember(self, kind: str, key: Hashable, compute: Callable[[], T], size: int = 1) -> T:
        """``compute()``, kept among the last ``size`` answers of its ``kind`` under ``key`` (which must say
        everything the answer depends on besides the graph); treat the answer as read-only."""
        store = self._memo.setdefault(kind, OrderedDict())
        if key in store:
            store.move_to_end(key)
            return store[key]
        value = store[key] = compute()
        if len(store) > size:
            store.popitem(last=False)
        return value

    def in_box(self, corners: np.ndarray) -> np.ndarray:
        """Positions (into ``ids``) of the lanes whose polygon intersects the polygon ``corners [4, 2]``
        (read-only)."""
        corners = np.ascontiguousarray(corners, dtype=np.float64)

        def query() -> np.ndarray:
            found = np.sort(self.tree.query(shapely.Polygon(corners), predicate="intersects"))
            found.flags.writeable = False
            return found

        return self.remember("in box", corners.tobytes(), query)

    def project(self, lane: int, point: np.ndarray) -> tuple[float, float, float]:
        """Closest point of ``lane``'s centerline to ``point``: ``(arc position, distance, lane heading)``."""
        i = self.position[lane]
        line, arc = self.centerlines[i], self.arc[i]
        a, b = line[:-1], line[1:]
        ab = b - a
        denom = np.maximum((ab * ab).sum(-1), 1e-12)
        t = np.clip(((point - a) * ab).sum(-1) / denom, 0.0, 1.0)
        closest = a + t[:, None] * ab
        d = np.linalg.norm(closest - point, axis=-1)
        k = int(np.argmin(d))
        heading = float(np.arctan2(ab[k, 1], ab[k, 0]))
        return float(arc[k] + t[k] * np.sqrt(denom[k])), float(d[k]), heading


def _direction_quads(
    segments: Sequence[LaneSegment], piece_m: float = 4.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every lane cut into quads about ``piece_m`` long along its boundaries resampled to a common parameter.

    Returns ``quads [Q, 4, 2]`` (world frame), ``direction [Q, 2]`` (unit direction of travel of each quad)
    and ``start [L + 1]``: lane ``i``'s quads are ``start[i]:start[i + 1]``.
    """
    quads, dirs, start = [], [], [0]
    for seg in segments:
        n = max(2, int(np.ceil(seg.length / piece_m)) + 1)
        left, right = resample_polyline(seg.left_boundary, n), resample_polyline(seg.right_boundary, n)
        d = np.diff(0.5 * (left + right), axis=0)
        d /= np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
        quads.append(np.stack([left[:-1], left[1:], right[1:], right[:-1]], axis=1))
        dirs.append(d)
        start.append(start[-1] + n - 1)
    return np.concatenate(quads), np.concatenate(dirs), np.array(start)
