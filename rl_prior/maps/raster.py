"""Actor-frame rasters on a ``RasterGrid``: the prior masks (reachable lanes, SDV route), the relaxed priors'
distance fields, and the model's input channels.

Polygons are filled with OpenCV ``fillPoly`` at 1/16-pixel fixed-point precision: a pixel is set when its
centre is inside, and may be set when the edge passes through it (centre up to half a pixel outside), so a
mask is the polygon dilated by at most half a pixel. One call per polygon: a single call with several
polygons fills their overlaps with the even-odd rule (overlapping lanes would cancel). Image layout follows
``rl_prior.grid``: row <-> x, col <-> y.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from rl_prior.geometry import actor_to_world, world_to_actor
from rl_prior.grid import RasterGrid
from rl_prior.maps.lane_graph import LaneGraph, LaneType, MarkType, SignalState
from rl_prior.maps.rules import TrafficRulesConfig, red_lanes

_SHIFT = 4  # fixed-point fractional bits passed to OpenCV
_ONE = 1 << _SHIFT

# The model's input raster, channel by channel (``input_raster`` returns [C, X, Y] float32 in this order).
INPUT_CHANNELS: tuple[str, ...] = (
    "drivable_lanes",  # 1 on vehicle and bus lane surfaces
    "solid_boundaries",  # 1 on lane boundaries with a solid line (single, double or mixed)
    "dashed_boundaries",  # 1 on lane boundaries with a dashed line (single, double or mixed)
    "lane_direction_cos",  # cos of the lane's direction of travel in the actor frame, on lane surfaces
    "lane_direction_sin",  # sin of it
    "red_lanes",  # 1 on lanes governed by a light that forbids entering (rules config: red, yellow?)
    "crosswalks",  # 1 on pedestrian crossings
)

_BYTE_LABELS = 255  # direction groups a uint8 label image holds (0 is no lane)

_SOLID = {m for m in MarkType if "SOLID" in m.value}
_DASHED = {m for m in MarkType if "DASH" in m.value}


def to_pixels(points_world: np.ndarray, pose: np.ndarray, grid: RasterGrid) -> np.ndarray:
    """World points ``[..., 2]`` -> OpenCV fixed-point pixel coordinates ``(col, row) * 16``, int32."""
    local = world_to_actor(np.asarray(points_world, dtype=np.float64), np.asarray(pose, dtype=np.float64))
    col = (local[..., 1] - grid.y_min) / grid.resolution - 0.5
    row = (local[..., 0] - grid.x_min) / grid.resolution - 0.5
    return np.round(np.stack([col, row], -1) * _ONE).astype(np.int32)


def _many_to_pixels(arrays: list[np.ndarray], pose: np.ndarray, grid: RasterGrid) -> list[np.ndarray]:
    """``to_pixels`` of several polylines in one vectorised transform."""
    if not arrays:
        return []
    px = to_pixels(np.concatenate(arrays), pose, grid)
    ends = np.cumsum([len(a) for a in arrays]).tolist()
    return [px[a:b] for a, b in zip([0, *ends[:-1]], ends, strict=True)]


def extent_corners(pose: np.ndarray, grid: RasterGrid) -> np.ndarray:
    """World-frame corners ``[4, 2]`` of the raster extent of an actor at ``pose``."""
    local = np.array(
        [
            [grid.x_min, grid.y_min],
            [grid.x_max, grid.y_min],
            [grid.x_max, grid.y_max],
            [grid.x_min, grid.y_max],
        ]
    )
    return actor_to_world(local, np.asarray(pose, dtype=np.float64))


def visible_lanes(graph: LaneGraph, pose: np.ndarray, grid: RasterGrid) -> set[int]:
    """Ids of the lanes whose polygon intersects the raster extent (an STRtree query)."""
    index = graph.index
    return {index.ids[i] for i in index.in_box(extent_corners(pose, grid))}


def fill_polygons(polygons_world: Iterable[np.ndarray], pose: np.ndarray, grid: RasterGrid) -> np.ndarray:
    """The union of world-frame polygons ``[P_i, 2]`` as an actor-frame bool mask ``[X, Y]``."""
    img = np.zeros(grid.shape, dtype=np.uint8)
    for px in _many_to_pixels(list(polygons_world), pose, grid):
        cv2.fillPoly(img, [px], 1, lineType=cv2.LINE_8, shift=_SHIFT)
    return img.view(bool)


def draw_polylines(
    lines_world: Iterable[np.ndarray], pose: np.ndarray, grid: RasterGrid, img: np.ndarray, value: float
) -> None:
    """Draw world-frame polylines 1 pixel wide into ``img`` (in place)."""
    px = _many_to_pixels(list(lines_world), pose, grid)
    if px:
        cv2.polylines(img, px, False, value, thickness=1, lineType=cv2.LINE_8, shift=_SHIFT)


def _fill_pixel_polygons(polygons: Iterable[np.ndarray], grid: RasterGrid) -> np.ndarray:
    img = np.zeros(grid.shape, dtype=np.uint8)
    for px in polygons:
        cv2.fillPoly(img, [px], 1, lineType=cv2.LINE_8, shift=_SHIFT)
    return img.view(bool)


def _visible_outlines(graph: LaneGraph, pose: np.ndarray, grid: RasterGrid) -> tuple[np.ndarray, list[np.ndarray]]:
    """Positions (into ``graph.index.ids``) of the lanes in the raster extent of ``pose`` and their outlines
    in pixels, kept per pose: an actor's input raster and prior masks draw the same lanes, and a stopped actor
    keeps its pose."""
    pose = np.asarray(pose, dtype=np.float64)
    index = graph.index

    def view() -> tuple[np.ndarray, list[np.ndarray]]:
        visible = index.in_box(extent_corners(pose, grid))
        return visible, _many_to_pixels([index.outlines[i] for i in visible], pose, grid)

    return index.remember("visible outlines", (pose.tobytes(), grid), view, size=64)


def lane_mask(graph: LaneGraph, lanes: Iterable[int], pose: np.ndarray, grid: RasterGrid) -> np.ndarray:
    """The union of the given lane segments' surfaces, ``[X, Y]`` bool in the frame of ``pose``."""
    lanes = frozenset(lanes)
    if not lanes:
        return np.zeros(grid.shape, dtype=bool)
    pose = np.asarray(pose, dtype=np.float64)

    def fill() -> np.ndarray:
        visible, outlines = _visible_outlines(graph, pose, grid)
        ids = graph.index.ids
        return _fill_pixel_polygons((px for i, px in zip(visible, outlines, strict=True) if ids[i] in lanes), grid)

    # kept per pose and lanes (an actor's reachable lanes and the route stay while it stands), a copy returned
    return graph.index.remember("lane mask", (pose.tobytes(), grid, lanes), fill, size=256).copy()


def reachable_distance_field(mask: np.ndarray, grid: RasterGrid) -> np.ndarray:
    """Relaxation "distance to boundary": per pixel, the distance (m) to the nearest pixel of ``mask`` (0
    inside). An empty mask gives all zeros: nothing is reachable, so nothing is pulled anywhere (as Eq. 1)."""
    if not mask.any():
        return np.zeros(grid.shape, dtype=np.float32)
    outside = (~mask).astype(np.uint8)
    return cv2.distanceTransform(outside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * np.float32(grid.resolution)


def centerline_distance_field(graph: LaneGraph, lanes: Iterable[int], pose: np.ndarray, grid: RasterGrid) -> np.ndarray:
    """Relaxation "distance to centerline": per pixel, the distance (m) to the nearest centerline of the given
    lanes (pixel-centre precision). No lane in view gives all zeros."""
    img = np.ones(grid.shape, dtype=np.uint8)
    draw_polylines((graph.segments[lane].centerline for lane in lanes), pose, grid, img, 0)
    if img.all():
        return np.zeros(grid.shape, dtype=np.float32)
    return cv2.distanceTransform(img, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * np.float32(grid.resolution)


def input_raster(
    graph: LaneGraph,
    signal_states: Mapping[int, SignalState] | None,
    position: np.ndarray,
    heading: float,
    grid: RasterGrid | None = None,
    rules: TrafficRulesConfig | None = None,
) -> np.ndarray:
    """The model's map input in the actor frame: ``[C, X, Y]`` float32, channels as in ``INPUT_CHANNELS``.

    Only lanes intersecting the extent are drawn (STRtree query); the lane direction comes from quads a few
    metres long (``LaneIndex.quads``), each filled with its direction of travel rotated into the actor frame.
    """
    grid = grid or RasterGrid()
    rules = rules or TrafficRulesConfig()
    pose = np.array([position[0], position[1], heading], dtype=np.float64)
    # the channels of the map alone, kept per pose: a stopped actor keeps its pose over prediction times
    binary, direction = graph.index.remember(
        "map channels", (pose.tobytes(), grid), lambda: _map_channels(graph, pose, grid), size=64
    )
    out = np.empty((len(INPUT_CHANNELS), *grid.shape), dtype=np.float32)
    out[0:3], out[3:5], out[6] = binary[0:3], direction, binary[3]
    out[5] = lane_mask(graph, _red_lanes(graph, signal_states or {}, rules), pose, grid)
    return out


def _map_channels(graph: LaneGraph, pose: np.ndarray, grid: RasterGrid) -> tuple[np.ndarray, np.ndarray]:
    """``input_raster``'s channels that do not depend on signal states: drivable lanes, solid and dashed
    boundaries, crosswalks ``[4, X, Y]`` uint8 0/1, and the lane direction ``[2, X, Y]`` float32."""
    index = graph.index
    layers = _layers(graph)
    visible, outlines = _visible_outlines(graph, pose, grid)
    vehicle = layers.drivable[visible].tolist()
    drivable = visible[layers.drivable[visible]]
    binary = np.zeros((4, *grid.shape), dtype=np.uint8)
    direction = np.zeros((2, *grid.shape), dtype=np.float32)
    binary[0] = _fill_pixel_polygons((px for px, v in zip(outlines, vehicle, strict=True) if v), grid)
    draw_polylines([line for i in visible.tolist() for line in layers.solid[i]], pose, grid, binary[1], 1)
    draw_polylines([line for i in visible.tolist() for line in layers.dashed[i]], pose, grid, binary[2], 1)
    # crosswalks whose box is a pixel or more off the extent's box draw nothing: skipped (the same raster)
    corners = extent_corners(pose, grid)
    lo, hi = corners.min(0) - grid.resolution, corners.max(0) + grid.resolution
    near = ((layers.crosswalk_boxes[:, 2:] >= lo) & (layers.crosswalk_boxes[:, :2] <= hi)).all(1)
    binary[3] = fill_polygons([graph.crosswalks[k] for k in np.flatnonzero(near)], pose, grid)
    if len(drivable):
        shown = np.zeros(len(index.ids), dtype=bool)
        shown[drivable] = True
        q = np.flatnonzero(shown[layers.quad_lane])  # the drivable lanes' quads, lane by lane
        lane = layers.quad_lane[q]
        quads = to_pixels(index.quads[q], pose, grid)  # [Q, 4, 2]
        # a quad wholly a pixel or more outside the image draws nothing: skipped (the same raster)
        lo, hi = quads.min(1), quads.max(1)  # (col, row)
        size = np.array([grid.shape[1], grid.shape[0]])
        inside = ((hi >= -_ONE) & (lo < (size + 1) * _ONE)).all(1)
        quads, q, lane = quads[inside], q[inside], lane[inside]
        c, s = np.cos(pose[2]), np.sin(pose[2])
        d = index.quad_direction[q]
        cos_sin = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)
        # consecutive quads of one lane with the same value as stored (float32; straight stretches) are filled
        # in one call: they only touch, so their union is what filling them one by one leaves. The calls fill
        # the group's number into a label image (the last group drawn at a pixel wins, as with the values),
        # which then looks the values up: cheaper than filling two float channels.
        stored = cos_sin.astype(np.float32)
        starts = np.flatnonzero(np.concatenate([[True], (lane[1:] != lane[:-1]) | (stored[1:] != stored[:-1]).any(1)]))
        few = len(starts) <= _BYTE_LABELS  # labels fit a byte: OpenCV's table lookup, else numpy's
        label = np.zeros(grid.shape, dtype=np.uint8 if few else np.int32)
        for g, (a, b) in enumerate(zip(starts.tolist(), [*starts[1:].tolist(), len(q)], strict=True)):
            cv2.fillPoly(label, quads[a:b], g + 1, lineType=cv2.LINE_8, shift=_SHIFT)
        table = np.zeros((256 if few else len(starts) + 1, 2), dtype=np.float32)  # label 0: no lane, 0
        table[1 : len(starts) + 1] = stored[starts]
        for channel, column in ((0, table[:, 0].copy()), (1, table[:, 1].copy())):
            if few:
                cv2.LUT(label, column, dst=direction[channel])
            else:
                np.take(column, label, out=direction[channel])
    binary.flags.writeable = direction.flags.writeable = False
    return binary, direction


@dataclass(frozen=True)
class _Layers:
    """Per lane (position in ``LaneIndex.ids``): drawn on the drivable channel, its boundary lines with a solid
    and with a dashed marking; per direction quad, its lane; per crosswalk, its box."""

    drivable: np.ndarray
    solid: list[list[np.ndarray]]
    dashed: list[list[np.ndarray]]
    quad_lane: np.ndarray
    crosswalk_boxes: np.ndarray  # [K, 4] min x, min y, max x, max y of each crosswalk


def _layers(graph: LaneGraph) -> _Layers:
    def layers() -> _Layers:
        segs = [graph.segments[lane] for lane in graph.index.ids]
        marks = [((s.left_mark, s.left_boundary), (s.right_mark, s.right_boundary)) for s in segs]
        return _Layers(
            drivable=np.array([s.lane_type in (LaneType.VEHICLE, LaneType.BUS) for s in segs], dtype=bool),
            solid=[[line for m, line in sides if m in _SOLID] for sides in marks],
            dashed=[[line for m, line in sides if m in _DASHED] for sides in marks],
            quad_lane=np.repeat(np.arange(len(segs)), np.diff(graph.index.quad_start)),
            crosswalk_boxes=np.array(
                [[*np.min(c, 0), *np.max(c, 0)] for c in graph.crosswalks], dtype=np.float64
            ).reshape(-1, 4),
        )

    return graph.index.remember("raster layers", None, layers)


def _red_lanes(graph: LaneGraph, signal_states: Mapping[int, SignalState], rules: TrafficRulesConfig) -> set[int]:
    """``rules.red_lanes``, kept: every actor at one prediction time has the same."""
    key = (rules, tuple(sorted(signal_states.items())))
    return graph.index.remember("red lanes", key, lambda: red_lanes(graph, signal_states, rules))
