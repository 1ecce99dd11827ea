"""Traffic rules as lane-graph pruning (paper III-A, "Lane infraction" and "Traffic light violation").

The graph's directed edges are successors (along the direction of travel) and lane changes into the left and
right neighbour. Each rule is one named function that takes edges and returns fewer edges;
``apply_traffic_rules`` composes them. Predecessor edges are not traversed: reachability only moves forward.

Marking semantics (mixed markings). Argoverse 2 names a two-line marking from the inside out, as seen by the
lane that owns the boundary: "``DASHED_SOLID`` means that the dashed line is adjacent to the lane carrying the
property and the solid line is adjacent to the neighbor lane" (av2-api, ``src/av2/rendering/map.py``,
``EgoViewMapRenderer.render_lane_boundary_egoview``). The AV2 samples agree: wherever a lane's right boundary
is ``DASH_SOLID_YELLOW`` its right neighbour's left boundary is ``SOLID_DASH_YELLOW`` (one paint, two views).
A driver may cross a two-line marking only when the line on their own side is dashed, so:

- ``DASH_SOLID_*`` on lane A's boundary: crossable from A, not into A;
- ``SOLID_DASH_*``: crossable into A, not from A;
- ``DASHED_*``, ``DOUBLE_DASH_*``, ``NONE`` (no paint): crossable both ways; ``SOLID_*``, ``DOUBLE_SOLID_*``:
  neither way; ``UNKNOWN``: configurable (default crossable: absence of evidence bars nothing).

Both lanes annotate the shared boundary; a lane change A -> B is kept only if A's marking allows leaving A
and B's marking allows entering B (conservative when the two annotations disagree).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

import numpy as np

from rl_prior.maps.lane_graph import LaneGraph, LaneType, MarkType, SignalState


class EdgeKind(str, Enum):
    SUCCESSOR = "successor"
    LEFT = "left"
    RIGHT = "right"


class Edge(NamedTuple):
    """A directed lane-graph edge. ``oncoming``: a lane change into a lane with traffic the other way."""

    target: int
    kind: EdgeKind
    oncoming: bool = False


Edges = dict[int, tuple[Edge, ...]]


@dataclass(frozen=True)
class TrafficRulesConfig:
    """Which edges the traffic rules remove."""

    yellow_is_red: bool = False  # a yellow light also removes the edges into the lanes it governs
    unknown_signal_is_red: bool = False  # a signal whose state is UNKNOWN is treated as red
    unknown_mark_crossable: bool = True  # an UNKNOWN marking may be crossed
    oncoming_lane_changes: bool = False  # lane changes into oncoming lanes (overtaking) where markings allow
    vehicle_lane_types: tuple[LaneType, ...] = (LaneType.VEHICLE, LaneType.BUS)  # lanes a vehicle may enter


_DASHED = {
    MarkType.NONE,
    MarkType.DASHED_WHITE,
    MarkType.DASHED_YELLOW,
    MarkType.DOUBLE_DASH_WHITE,
    MarkType.DOUBLE_DASH_YELLOW,
}
_CROSSABLE_FROM_OWNER = _DASHED | {MarkType.DASH_SOLID_WHITE, MarkType.DASH_SOLID_YELLOW}
_CROSSABLE_INTO_OWNER = _DASHED | {MarkType.SOLID_DASH_WHITE, MarkType.SOLID_DASH_YELLOW}


def crossable(mark: MarkType, *, from_owner: bool, unknown_crossable: bool = True) -> bool:
    """Whether a boundary with marking ``mark`` may be crossed leaving (``from_owner``) or entering the lane
    that owns it (inside-out semantics of mixed markings; see the module docstring)."""
    if mark is MarkType.UNKNOWN:
        return unknown_crossable
    return mark in (_CROSSABLE_FROM_OWNER if from_owner else _CROSSABLE_INTO_OWNER)


def _is_oncoming(graph: LaneGraph, a: int, b: int) -> bool:
    da = graph.segments[a].centerline[-1] - graph.segments[a].centerline[0]
    db = graph.segments[b].centerline[-1] - graph.segments[b].centerline[0]
    return float(np.dot(da, db)) < 0.0


def lane_graph_edges(graph: LaneGraph) -> Edges:
    """All directed edges of the map before any traffic rule: successors and lane changes into neighbours
    (built once per graph, a copy returned)."""
    return dict(graph.index.remember("lane graph edges", None, lambda: _lane_graph_edges(graph)))


def _lane_graph_edges(graph: LaneGraph) -> Edges:
    edges: Edges = {}
    for lane, seg in graph.segments.items():
        out = [Edge(s, EdgeKind.SUCCESSOR) for s in seg.successors]
        for kind, nb in ((EdgeKind.LEFT, seg.left_neighbor), (EdgeKind.RIGHT, seg.right_neighbor)):
            if nb is not None:
                out.append(Edge(nb, kind, _is_oncoming(graph, lane, nb)))
        edges[lane] = tuple(out)
    return edges


def lane_change_allowed(graph: LaneGraph, source: int, edge: Edge, unknown_crossable: bool = True) -> bool:
    """Lane infraction: may a vehicle in ``source`` change into ``edge.target`` across the shared boundary?"""
    src, dst = graph.segments[source], graph.segments[edge.target]
    leaving = src.left_mark if edge.kind is EdgeKind.LEFT else src.right_mark
    # The target's side of the shared boundary: the opposite side for same-direction lanes, the same side for
    # oncoming lanes (two lanes facing each other share their left boundaries).
    target_left = (edge.kind is EdgeKind.RIGHT) != edge.oncoming
    entering = dst.left_mark if target_left else dst.right_mark
    return crossable(leaving, from_owner=True, unknown_crossable=unknown_crossable) and crossable(
        entering, from_owner=False, unknown_crossable=unknown_crossable
    )


def prune_lane_infractions(graph: LaneGraph, edges: Edges, config: TrafficRulesConfig = TrafficRulesConfig()) -> Edges:
    """Remove lane changes across a marking that may not be crossed from that side."""
    return {
        lane: tuple(
            e
            for e in out
            if e.kind is EdgeKind.SUCCESSOR or lane_change_allowed(graph, lane, e, config.unknown_mark_crossable)
        )
        for lane, out in edges.items()
    }


def prune_oncoming_lane_changes(edges: Edges) -> Edges:
    """Remove lane changes into oncoming lanes (AV2 lists an oncoming lane as the left neighbour on undivided
    roads); a vehicle there would drive against the lane's direction of travel."""
    return {lane: tuple(e for e in out if not e.oncoming) for lane, out in edges.items()}


def prune_lanes_closed_to_vehicles(
    graph: LaneGraph, edges: Edges, lane_types: tuple[LaneType, ...] = (LaneType.VEHICLE, LaneType.BUS)
) -> Edges:
    """Remove edges into lanes a vehicle may not use (AV2 ``lane_type``: bike lanes by default)."""
    return {
        lane: tuple(e for e in out if graph.segments[e.target].lane_type in lane_types) for lane, out in edges.items()
    }


def red_lanes(
    graph: LaneGraph,
    signal_states: Mapping[int, SignalState],
    config: TrafficRulesConfig = TrafficRulesConfig(),
) -> set[int]:
    """Lanes governed by a signal whose state forbids entering (red; yellow and unknown as configured)."""
    forbidding = {SignalState.RED}
    if config.yellow_is_red:
        forbidding.add(SignalState.YELLOW)
    if config.unknown_signal_is_red:
        forbidding.add(SignalState.UNKNOWN)
    return {lane for lane, state in graph.governing_state(signal_states).items() if state in forbidding}


def prune_red_lights(
    graph: LaneGraph,
    edges: Edges,
    signal_states: Mapping[int, SignalState],
    config: TrafficRulesConfig = TrafficRulesConfig(),
) -> Edges:
    """Traffic light violation: remove every edge into a lane governed by a red light (a vehicle already on
    such a lane is associated to it and keeps it)."""
    red = red_lanes(graph, signal_states, config)
    if not red:
        return edges
    return {lane: tuple(e for e in out if e.target not in red) for lane, out in edges.items()}


def apply_traffic_rules(
    graph: LaneGraph,
    signal_states: Mapping[int, SignalState] | None = None,
    config: TrafficRulesConfig = TrafficRulesConfig(),
) -> Edges:
    """The lane graph's edges after every traffic rule: lane infractions, oncoming lanes, lanes closed to
    vehicles (these three once per graph and config: they do not change over time), red lights."""

    def static() -> Edges:
        edges = prune_lane_infractions(graph, lane_graph_edges(graph), config)
        edges = prune_lanes_closed_to_vehicles(graph, edges, config.vehicle_lane_types)
        return edges if config.oncoming_lane_changes else prune_oncoming_lane_changes(edges)

    edges = dict(graph.index.remember("static rules", config, static, size=8))
    return prune_red_lights(graph, edges, signal_states or {}, config)
