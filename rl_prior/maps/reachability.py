"""Reachable lanes and the SDV route (paper III-A and III-B), by bounded search over the pruned lane graph.

Distances are measured along centerlines. The search label of a lane is the distance the actor travels to
reach the lane's start (negative for the lane it is on: it is already ``s`` metres into it); following a
successor adds the current lane's length, a lane change adds nothing (it happens alongside forward travel).
A lane is reachable when its label is within the travel bound; the depth-first search keeps one state per
(lane, lane changes used) and re-expands a state only when it is reached with a smaller label, so it ends
with the exact shortest labels under the lane-change limit.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from rl_prior.maps.association import AssociationConfig, LaneAssociation, associate_lanes
from rl_prior.maps.lane_graph import LaneGraph
from rl_prior.maps.rules import Edge, EdgeKind, Edges


@dataclass(frozen=True)
class ReachabilityConfig:
    """The speed-aware travel bound ``clip(v * H + a_max * H^2 / 2, min_travel_m, v_max * H)``."""

    horizon_s: float = 5.0  # the prediction horizon H
    max_accel: float = 2.0  # a_max, m/s^2: how much faster than its current speed the actor may go
    max_speed: float = 35.0  # v_max, m/s: caps the bound on fast roads
    min_travel_m: float = 10.0  # a stopped actor may still pull away
    max_lane_changes: int = 2  # lane changes per path
    route_slack_m: float = 5.0  # the SDV route bound is at least its logged path length plus this


def travel_bound(speed: float, config: ReachabilityConfig = ReachabilityConfig()) -> float:
    """How far (metres) an actor at ``speed`` can travel within the horizon."""
    if not np.isfinite(speed) or speed < 0:
        raise ValueError(f"travel_bound: speed must be finite and >= 0, got {speed}")
    h = config.horizon_s
    return float(np.clip(speed * h + 0.5 * config.max_accel * h * h, config.min_travel_m, config.max_speed * h))


def bounded_search(
    graph: LaneGraph,
    edges: Edges,
    start: Mapping[int, float],
    bound: float,
    max_lane_changes: int = 2,
    reverse: bool = False,
) -> dict[int, float]:
    """Depth-first search from ``start`` (lane -> initial label) keeping lanes whose label is <= ``bound``.

    Forward (``reverse=False``): label = distance travelled to the lane's start. Reverse: edges are walked
    backwards and the label is the distance from the lane's start to the goal (a predecessor adds its own
    length). Lanes reached only through an oncoming lane change are kept but not expanded (one cannot follow
    an oncoming lane's successors). Returns lane -> shortest label.
    """
    length = graph.index.length_of
    step_edges: Mapping[int, Iterable[Edge]] = edges
    if reverse:
        step_edges = {}
        for src, out in edges.items():
            for e in out:
                step_edges.setdefault(e.target, []).append(Edge(src, e.kind, e.oncoming))

    best: dict[tuple[int, int], float] = {}  # (lane, lane changes used) -> label
    stack = [(lane, float(label), 0, False) for lane, label in start.items() if label <= bound]
    while stack:
        lane, label, changes, terminal = stack.pop()
        key = (lane, changes)
        if best.get(key, np.inf) <= label:
            continue
        best[key] = label
        if terminal:
            continue
        for e in step_edges.get(lane, ()):
            if e.kind is EdgeKind.SUCCESSOR:
                nxt = label + (length[e.target] if reverse else length[lane])
                n_changes = changes
            else:
                nxt, n_changes = label, changes + 1
                if n_changes > max_lane_changes:
                    continue
            if nxt <= bound:
                stack.append((e.target, nxt, n_changes, e.oncoming))
    out: dict[int, float] = {}
    for (lane, _), label in best.items():
        out[lane] = min(out.get(lane, np.inf), label)
    return out


def _start_labels(graph: LaneGraph, lanes: Iterable[int], position: np.ndarray) -> dict[int, float]:
    return {lane: -graph.index.project(lane, position)[0] for lane in lanes}


def reachable_lanes(
    graph: LaneGraph,
    edges: Edges,
    association: LaneAssociation,
    position: np.ndarray,
    speed: float,
    config: ReachabilityConfig = ReachabilityConfig(),
) -> set[int]:
    """The lanes reachable within the horizon from the associated lanes, over the pruned ``edges``."""
    if not association.lanes:
        return set()
    start = _start_labels(graph, association.lanes, np.asarray(position, dtype=np.float64))
    return set(bounded_search(graph, edges, start, travel_bound(speed, config), config.max_lane_changes))


@dataclass(frozen=True)
class SdvRoute:
    """The SDV route: ``lanes`` (empty when start or target has no lane); ``status`` for counting:
    ``ok``, ``unruled`` (the target is only reachable ignoring traffic rules), ``no_start``, ``no_target``,
    ``unreachable``."""

    lanes: frozenset[int]
    status: str


def _path_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=-1).sum()) if len(points) > 1 else 0.0


def sdv_route(
    graph: LaneGraph,
    edges: Edges,
    position: np.ndarray,
    heading: float,
    future: np.ndarray,
    length: float = 4.5,
    width: float = 2.0,
    speed: float = 0.0,
    unruled_edges: Edges | None = None,
    config: ReachabilityConfig = ReachabilityConfig(),
    association: AssociationConfig | None = None,
) -> SdvRoute:
    """The union of lane segments the SDV can travel within the horizon to reach its target lane.

    The target lane stands in for the paper's route planner: the lane(s) of the SDV's last valid logged
    position ``future [T, 2]`` (world frame, NaN rows = not logged), heading that of its last displacement.
    A lane is on the route when some path start -> lane -> target is within the bound: its forward label plus
    its reverse label (distance from its start to the target) is at most the bound. The bound is the SDV's
    travel bound, raised to the logged path length plus ``route_slack_m`` so the logged path always fits.
    If the rules cut the target off (the SDV itself changed lanes over a solid line), ``unruled_edges``, when
    given, is searched instead and the status says so.
    """
    position = np.asarray(position, dtype=np.float64)
    future = np.asarray(future, dtype=np.float64)
    association = association or AssociationConfig()
    start_assoc = associate_lanes(graph, position, heading, length, width, association)
    if not start_assoc.lanes:
        return SdvRoute(frozenset(), "no_start")
    valid = np.isfinite(future).all(-1)
    if not valid.any():
        return SdvRoute(frozenset(), "no_target")
    path = np.concatenate([position[None], future[valid]])
    goal = path[-1]
    moved = path[-1] - path[-2] if len(path) > 1 else np.zeros(2)
    goal_heading = float(np.arctan2(moved[1], moved[0])) if np.linalg.norm(moved) > 0.2 else heading
    target = associate_lanes(graph, goal, goal_heading, length, width, association)
    if not target.lanes:
        return SdvRoute(frozenset(), "no_target")
    bound = max(travel_bound(speed, config), _path_length(path) + config.route_slack_m)
    start = _start_labels(graph, start_assoc.lanes, position)
    goal_labels = {lane: graph.index.project(lane, goal)[0] for lane in target.lanes}
    for status, es in (("ok", edges), ("unruled", unruled_edges)):
        if es is None:
            continue
        fwd = bounded_search(graph, es, start, bound, config.max_lane_changes)
        # a reverse label runs from a lane's *start* to the goal, so on the SDV's own lane it also counts the arc
        # the SDV is along it (its forward label is minus that arc): the reverse search must reach that far past
        # the bound, or the SDV's own lane drops out of its route whenever it is far along a long lane
        behind = max(0.0, -min(start.values()))
        bwd = bounded_search(graph, es, goal_labels, bound + behind, config.max_lane_changes, reverse=True)
        lanes = frozenset(lane for lane in fwd if lane in bwd and fwd[lane] + bwd[lane] <= bound)
        if lanes & set(target.lanes):
            return SdvRoute(lanes, status)
    return SdvRoute(frozenset(), "unreachable")
