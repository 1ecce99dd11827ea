"""WOMD ``Scenario`` records encoded with the project's schema, for the reader tests: a signalised junction.

Lanes (10 Hz, 91 steps, current_time_index 10), all along +x unless said:

- 1: approach, x -60..0 (y 0); exits 2 and 5. Its right neighbour is 11 (y -3.6, x -60..0, exits 2).
- 2: straight through the junction, x 0..20, the signalised lane (stop point at its start, x 0); exits 3.
- 3: after the junction, x 20..80.
- 5: right turn from (0, 0) to (12, -12) (a quarter circle), then 6 south-bound to (12, -62).

A road line (solid white) bounds 1 on its left and a broken white line separates 1 and 11. The SDC drives
lane 1 from x -40 at 8 m/s; track 7 drives lane 11 from x -50 at 10 m/s; a pedestrian stands at (5, 8).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rl_prior.data.womd import schema

T = 91
CURRENT = 10
RED_LANE = 2


def _line(x0: float, y0: float, x1: float, y1: float, step: float = 0.5) -> np.ndarray:
    n = int(np.ceil(np.hypot(x1 - x0, y1 - y0) / step)) + 1
    return np.stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)], -1)


def _arc() -> np.ndarray:
    a = np.linspace(np.pi / 2, 0.0, 40)  # centre (0, -12), radius 12: from (0, 0) to (12, -12)
    return np.stack([12.0 * np.cos(a), -12.0 + 12.0 * np.sin(a)], -1)


LANES: dict[int, tuple[np.ndarray, tuple[int, ...]]] = {
    1: (_line(-60, 0, 0, 0), (2, 5)),
    11: (_line(-60, -3.6, 0, -3.6), (2,)),
    2: (_line(0, 0, 20, 0), (3,)),
    3: (_line(20, 0, 80, 0), ()),
    5: (_arc(), (6,)),
    6: (_line(12, -12, 12, -62), ()),
}


def _points(field: object, pts: np.ndarray) -> None:
    for x, y in pts:
        p = field.add()
        p.x, p.y, p.z = float(x), float(y), 0.0


def junction_scenario(
    lane_states: Callable[[int], dict[int, int]] = lambda t: {RED_LANE: 4},
    stop_points: dict[int, tuple[float, float]] | None = None,
    scenario_id: str = "junction",
) -> bytes:
    """The serialized record. ``lane_states(t)``: lane id -> ``TrafficSignalLaneState.State`` at step ``t``
    (default: lane 2 red throughout); ``stop_points``: lane id -> stop point (default: the lane's start)."""
    msg = schema.Scenario()
    msg.scenario_id = scenario_id
    msg.timestamps_seconds.extend(0.1 * np.arange(T))
    msg.current_time_index = CURRENT
    entries: dict[int, list[int]] = {}
    for lane_id, (_, exits) in LANES.items():
        for e in exits:
            entries.setdefault(e, []).append(lane_id)
    for lane_id, (pts, exits) in LANES.items():
        f = msg.map_features.add()
        f.id = lane_id
        f.lane.type = schema.LANE_TYPE_SURFACE_STREET
        _points(f.lane.polyline, pts)
        f.lane.exit_lanes.extend(exits)
        f.lane.entry_lanes.extend(entries.get(lane_id, []))
    n1 = len(LANES[1][0])
    lane1 = msg.map_features[0].lane
    left = lane1.left_boundaries.add()
    left.lane_start_index, left.lane_end_index, left.boundary_feature_id, left.boundary_type = 0, n1 - 1, 100, 2
    right = lane1.right_boundaries.add()
    right.lane_start_index, right.lane_end_index, right.boundary_feature_id, right.boundary_type = 0, n1 - 1, 101, 1
    nb = lane1.right_neighbors.add()
    nb.feature_id, nb.self_start_index, nb.self_end_index = 11, 0, n1 - 1
    nb.neighbor_start_index, nb.neighbor_end_index = 0, n1 - 1
    lane11 = msg.map_features[1].lane
    nb = lane11.left_neighbors.add()
    nb.feature_id, nb.self_start_index, nb.self_end_index = 1, 0, n1 - 1
    b = lane11.left_boundaries.add()
    b.lane_start_index, b.lane_end_index, b.boundary_feature_id, b.boundary_type = 0, n1 - 1, 101, 1
    for fid, kind, y in ((100, 2, 1.8), (101, 1, -1.8)):
        f = msg.map_features.add()
        f.id = fid
        f.road_line.type = kind
        _points(f.road_line.polyline, _line(-60, y, 0, y, 5.0))
    f = msg.map_features.add()
    f.id = 200
    _points(f.crosswalk.polygon, np.array([[2.0, -6.0], [6.0, -6.0], [6.0, 6.0], [2.0, 6.0]]))
    f = msg.map_features.add()
    f.id = 300
    f.stop_sign.lane.extend([6])
    f.stop_sign.position.x, f.stop_sign.position.y = 14.0, -20.0

    t = 0.1 * np.arange(T)
    tracks = [
        (0, schema.TRACK_TYPE_VEHICLE, -40.0 + 8.0 * t, np.full(T, 0.0), 8.0, 0.0, (4.8, 2.0)),
        (7, schema.TRACK_TYPE_VEHICLE, -50.0 + 10.0 * t, np.full(T, -3.6), 10.0, 0.0, (4.5, 1.9)),
        (9, schema.TRACK_TYPE_PEDESTRIAN, np.full(T, 5.0), np.full(T, 8.0), 0.0, 0.0, (0.8, 0.8)),
    ]
    for tid, kind, xs, ys, vx, vy, (length, width) in tracks:
        track = msg.tracks.add()
        track.id, track.object_type = tid, kind
        for k in range(T):
            s = track.states.add()
            s.center_x, s.center_y, s.center_z = float(xs[k]), float(ys[k]), 0.0
            s.length, s.width, s.height, s.heading = length, width, 1.5, 0.0
            s.velocity_x, s.velocity_y, s.valid = vx, vy, True
    msg.sdc_track_index = 0
    req = msg.tracks_to_predict.add()
    req.track_index, req.difficulty = 1, 1
    msg.objects_of_interest.extend([7])
    stop_points = stop_points or {}
    for k in range(T):
        dyn = msg.dynamic_map_states.add()
        for lane_id, state in lane_states(k).items():
            ls = dyn.lane_states.add()
            ls.lane, ls.state = lane_id, state
            x, y = stop_points.get(lane_id, tuple(LANES[lane_id][0][0]))
            ls.stop_point.x, ls.stop_point.y = float(x), float(y)
    return msg.SerializeToString()
