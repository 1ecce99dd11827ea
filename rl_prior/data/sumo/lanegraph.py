"""A SUMO network as the library's ``LaneGraph``: lane polygons from shapes and widths, successors across
junctions, neighbours within an edge, markings from lane-change permissions, one signal per signal link.

Markings: between two lanes of one edge the divider is ``SOLID_WHITE`` on a side where SUMO forbids passenger
cars to change lanes (``changeLeft`` / ``changeRight`` without ``passenger``), else ``DASHED_WHITE``; the
rightmost boundary is ``SOLID_WHITE``, the leftmost (towards oncoming traffic) ``DOUBLE_SOLID_YELLOW``;
paths across a junction have none. Each ``(traffic light, link index)`` becomes one ``TrafficSignal`` governing
the first lane of its connection across the junction, so the red-light rule forbids entering it. Sidewalks
are left out (pedestrians only); pedestrian crossings become the graph's crosswalks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rl_prior.data.sumo.netfile import SumoLane, SumoNetwork
from rl_prior.maps.lane_graph import LaneGraph, LaneSegment, LaneType, MarkType, SignalState, TrafficSignal

CAR = "passenger"
# SUMO's signal characters (``getRedYellowGreenState``): G/g green (g: permissive, yield), y yellow, r red,
# u red-yellow (still red), s stop sign (treated as green after stopping), o/O off.
SIGNAL_CHARS: dict[str, SignalState] = {
    "G": SignalState.GREEN,
    "g": SignalState.GREEN,
    "s": SignalState.GREEN,
    "y": SignalState.YELLOW,
    "Y": SignalState.YELLOW,
    "r": SignalState.RED,
    "R": SignalState.RED,
    "u": SignalState.RED,
    "o": SignalState.UNKNOWN,
    "O": SignalState.UNKNOWN,
}


@dataclass
class NetworkGraph:
    """The lane graph of a network and the maps from SUMO ids to its integer ids."""

    graph: LaneGraph
    lane_ids: dict[str, int]  # SUMO lane id -> lane-graph id
    signal_ids: dict[tuple[str, int], int]  # (traffic light, link index) -> signal id
    network: SumoNetwork


def _lane_type(lane: SumoLane) -> LaneType | None:
    if lane.permits(CAR):
        return LaneType.VEHICLE
    if lane.permits("bus"):
        return LaneType.BUS
    if lane.permits("bicycle"):
        return LaneType.BIKE
    return None  # sidewalks, rail


def _offset(line: np.ndarray, d: float) -> np.ndarray:
    """The polyline moved ``d`` metres to its left (mitred joints)."""
    seg = np.diff(line, axis=0)
    seg /= np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-9)
    normal = np.stack([-seg[:, 1], seg[:, 0]], axis=1)
    vertex = np.concatenate([normal[:1], normal[:-1] + normal[1:], normal[-1:]], axis=0)
    vertex /= np.maximum(np.linalg.norm(vertex, axis=1, keepdims=True), 1e-9)
    cos = np.ones(len(line))
    cos[1:-1] = np.clip(np.einsum("ij,ij->i", vertex[1:-1], normal[:-1]), 0.3, 1.0)
    return line + vertex * (d / cos)[:, None]


def _clean(shape: np.ndarray) -> np.ndarray:
    """Drop repeated points; a zero-length shape becomes a 0.1 m stub so it still has a direction."""
    keep = np.concatenate([[True], np.linalg.norm(np.diff(shape, axis=0), axis=1) > 1e-6])
    shape = shape[keep]
    if len(shape) < 2:
        shape = np.array([shape[0], shape[0] + [0.1, 0.0]])
    return shape


def _mark(lane: SumoLane, side: str) -> MarkType:
    allowed = lane.change_left if side == "left" else lane.change_right
    return MarkType.DASHED_WHITE if allowed is None or CAR in allowed else MarkType.SOLID_WHITE


def network_lane_graph(net: SumoNetwork) -> NetworkGraph:
    """Convert ``net`` (see the module docstring for the markings and signals)."""
    kept = {lid: lane for lid, lane in sorted(net.lanes.items()) if _lane_type(lane) is not None}
    ids = {lid: i for i, lid in enumerate(kept)}
    succ = net.successors()
    pred: dict[str, list[str]] = {lid: [] for lid in kept}
    for a, outs in succ.items():
        for b in outs:
            if a in kept and b in kept:
                pred[b].append(a)
    neighbours: dict[str, tuple[str | None, str | None]] = {}
    for _, _, lanes in net.edges.values():
        lanes = [lid for lid in lanes if lid in kept]
        for i, lid in enumerate(lanes):
            neighbours[lid] = (lanes[i + 1] if i + 1 < len(lanes) else None, lanes[i - 1] if i > 0 else None)
    segments = {}
    for lid, lane in kept.items():
        center = _clean(lane.shape)
        left, right = neighbours.get(lid, (None, None))
        if lane.internal:
            marks = (MarkType.NONE, MarkType.NONE)
        else:
            marks = (
                _mark(lane, "left") if left else MarkType.DOUBLE_SOLID_YELLOW,
                _mark(lane, "right") if right else MarkType.SOLID_WHITE,
            )
        segments[ids[lid]] = LaneSegment(
            id=ids[lid],
            centerline=center,
            left_boundary=_offset(center, lane.width / 2),
            right_boundary=_offset(center, -lane.width / 2),
            lane_type=_lane_type(lane),
            is_intersection=lane.internal,
            left_mark=marks[0],
            right_mark=marks[1],
            successors=tuple(ids[s] for s in succ.get(lid, ()) if s in kept),
            predecessors=tuple(ids[p] for p in pred[lid]),
            left_neighbor=None if left is None else ids[left],
            right_neighbor=None if right is None else ids[right],
        )
    links = {k: v for k, v in sorted(net.signal_links().items()) if v in kept}
    signal_ids = {k: i for i, k in enumerate(links)}
    signals = {i: TrafficSignal(id=i, governed_lanes=(ids[links[k]],)) for k, i in signal_ids.items()}
    crosswalks = []
    for shape, width in net.crossings:
        line = _clean(shape)
        crosswalks.append(np.concatenate([_offset(line, width / 2), _offset(line, -width / 2)[::-1]]))
    return NetworkGraph(LaneGraph(segments=segments, signals=signals, crosswalks=crosswalks), ids, signal_ids, net)
