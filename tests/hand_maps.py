"""Hand-built lane graphs with known answers, for the map-prior tests."""

from __future__ import annotations

import numpy as np

from rl_prior.maps.lane_graph import LaneGraph, LaneSegment, MarkType, SignalState, TrafficSignal

LANE_WIDTH = 3.5


def lane(
    lane_id: int,
    start,
    end,
    *,
    left_mark: MarkType = MarkType.NONE,
    right_mark: MarkType = MarkType.NONE,
    successors=(),
    left=None,
    right=None,
    is_intersection: bool = False,
    width: float = LANE_WIDTH,
    n: int = 5,
) -> LaneSegment:
    """A straight lane from ``start`` to ``end`` (world frame) of the given width."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    d = (end - start) / np.linalg.norm(end - start)
    normal = np.array([-d[1], d[0]]) * width / 2  # to the left of travel
    t = np.linspace(0, 1, n)[:, None]
    centre = start + t * (end - start)
    return LaneSegment(
        id=lane_id,
        centerline=centre,
        left_boundary=centre + normal,
        right_boundary=centre - normal,
        is_intersection=is_intersection,
        left_mark=left_mark,
        right_mark=right_mark,
        successors=tuple(successors),
        left_neighbor=left,
        right_neighbor=right,
    )


def two_lane_road(divider_seen_from_left: MarkType, divider_seen_from_right: MarkType, length: float = 100.0):
    """Lanes 1 (left) and 2 (right), both heading +x, y = +1.75 and -1.75, one divider between them."""
    a = lane(1, (0, LANE_WIDTH / 2), (length, LANE_WIDTH / 2), right_mark=divider_seen_from_left, right=2)
    b = lane(2, (0, -LANE_WIDTH / 2), (length, -LANE_WIDTH / 2), left_mark=divider_seen_from_right, left=1)
    return LaneGraph(segments={1: a, 2: b})


def straight_road(n_segments: int = 10, segment_length: float = 10.0) -> LaneGraph:
    """One lane along +x cut into equal segments 1..n, each the successor of the previous."""
    segs = {}
    for i in range(1, n_segments + 1):
        x0 = (i - 1) * segment_length
        succ = (i + 1,) if i < n_segments else ()
        segs[i] = lane(i, (x0, 0.0), (x0 + segment_length, 0.0), successors=succ)
    return LaneGraph(segments=segs)


# The four-way intersection: approach lanes end 10 m before the centre, exits start 10 m after it. Each
# approach has one incoming lane (id 10*k+1), and connectors straight (10*k+2), left (10*k+3), right (10*k+4)
# into the exits (100+k) of the other arms. k: 0 = from west (heading +x), 1 = from south (+y), 2 = from east
# (-x), 3 = from north (-y). Signal k governs approach k's three connectors.
ARMS = {0: np.array([1.0, 0.0]), 1: np.array([0.0, 1.0]), 2: np.array([-1.0, 0.0]), 3: np.array([0.0, -1.0])}


def four_way_intersection(states: dict[int, SignalState]) -> tuple[LaneGraph, dict[int, SignalState]]:
    segs: dict[int, LaneSegment] = {}
    half = LANE_WIDTH / 2

    def right_of(d):
        return np.array([d[1], -d[0]])

    for k, d in ARMS.items():
        # incoming lane of arm k, on the right-hand side of its road, 50 m long, ending 10 m from the centre
        off = right_of(d) * half
        start, end = -d * 60 + off, -d * 10 + off
        straight, left, right = (k + 0) % 4, (k + 1) % 4, (k + 3) % 4
        segs[10 * k + 1] = lane(10 * k + 1, start, end, successors=(10 * k + 2, 10 * k + 3, 10 * k + 4))
        # exit lane towards direction d (used by the approach whose straight heading is d)
        segs[100 + k] = lane(100 + k, d * 10 + off, d * 60 + off)
        # connectors from this approach into the exits of direction straight / left / right
        for cid, target in ((10 * k + 2, straight), (10 * k + 3, left), (10 * k + 4, right)):
            t_dir = ARMS[target]
            t_start = t_dir * 10 + right_of(t_dir) * half
            segs[cid] = lane(cid, end, t_start, successors=(100 + target,), is_intersection=True)
    signals = {k: TrafficSignal(k, (10 * k + 2, 10 * k + 3, 10 * k + 4)) for k in ARMS}
    return LaneGraph(segments=segs, signals=signals), states
