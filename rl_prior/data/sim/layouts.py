"""Road layouts built from highway-env lanes, with the markings, successors and signals highway-env lacks.

World frame: right-handed, metres, right-hand traffic. highway-env's lane lateral coordinate is positive to
the left in this frame (``StraightLane.direction_lateral`` is the heading turned +90 degrees; ``CircularLane``
likewise for either turning sense), so ``position(s, +w/2)`` is a lane's left boundary.

A highway-env lane index is ``(from_node, to_node, id)``; lanes sharing the two nodes form one road, with
``id`` 0 the leftmost lane here. Everything the rules need per lane (its marks, its left/right neighbour,
all successors, the movement and signal of an intersection connector, whether its end is a stop line) is in
``LaneInfo``; ``Layout.lane_graph()`` exports it as the project's ``LaneGraph``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from highway_env.road.lane import AbstractLane, CircularLane, LineType, StraightLane
from highway_env.road.road import LaneIndex, RoadNetwork

from rl_prior.maps.lane_graph import LaneGraph, LaneSegment, MarkType, TrafficSignal

SOLID_MARKS = frozenset(
    {
        MarkType.SOLID_WHITE,
        MarkType.SOLID_YELLOW,
        MarkType.DOUBLE_SOLID_WHITE,
        MarkType.DOUBLE_SOLID_YELLOW,
    }
)
_LINE_TYPE = {MarkType.NONE: LineType.NONE, MarkType.DASHED_WHITE: LineType.STRIPED}


def _line_type(mark: MarkType) -> int:
    return _LINE_TYPE.get(mark, LineType.CONTINUOUS_LINE)


@dataclass
class LaneInfo:
    """What the traffic rules and the export need to know about one highway-env lane."""

    lane_id: int
    left_mark: MarkType = MarkType.NONE
    right_mark: MarkType = MarkType.NONE
    left: LaneIndex | None = None
    right: LaneIndex | None = None
    successors: list[LaneIndex] = field(default_factory=list)
    is_intersection: bool = False
    movement: str | None = None  # "left" | "straight" | "right" for intersection connectors
    signal: int | None = None  # the signal governing entry into this lane
    stop_line: bool = False  # the lane ends at a signalised stop line
    approach: bool = False  # on an approach road, where the lane must match the vehicle's turn
    conflicts: list[LaneIndex] = field(default_factory=list)  # connectors whose paths cross this one


@dataclass
class Phase:
    """Signals green together for ``green_s``, then yellow for ``yellow_s``, then all red ``all_red_s``."""

    signals: tuple[int, ...]
    green_s: float
    yellow_s: float = 3.0
    all_red_s: float = 1.5


@dataclass
class Layout:
    name: str
    network: RoadNetwork
    lanes: dict[LaneIndex, LaneInfo]
    entries: list[LaneIndex]  # where new vehicles enter
    signals: dict[int, tuple[LaneIndex, ...]] = field(default_factory=dict)  # signal id -> governed lanes
    phases: list[Phase] = field(default_factory=list)
    # for each approach lane (far and near sections): the lane id on that road a vehicle needs per movement
    turn_lanes: dict[str, tuple[int, ...]] = field(default_factory=dict)

    def lane(self, index: LaneIndex) -> AbstractLane:
        return self.network.get_lane(index)

    def divider(self, a: LaneIndex, b: LaneIndex) -> MarkType | None:
        """The marking crossed moving from lane ``a`` into its neighbour ``b`` (None if not neighbours)."""
        info = self.lanes[a]
        if info.left == b:
            return info.left_mark
        if info.right == b:
            return info.right_mark
        return None

    def lane_graph(self, step_m: float = 2.0) -> LaneGraph:
        """The layout as a ``LaneGraph``: polylines sampled every ``step_m`` metres, marks, signals."""
        segments: dict[int, LaneSegment] = {}
        ids = {index: info.lane_id for index, info in self.lanes.items()}
        for index, info in self.lanes.items():
            lane = self.lane(index)
            s = np.linspace(0.0, lane.length, max(2, int(np.ceil(lane.length / step_m)) + 1))
            half = lane.width_at(0.0) / 2

            def line(lat: float, lane: AbstractLane = lane, s: np.ndarray = s) -> np.ndarray:
                return np.array([lane.position(si, lat) for si in s], dtype=np.float64)

            segments[info.lane_id] = LaneSegment(
                id=info.lane_id,
                centerline=line(0.0),
                left_boundary=line(half),
                right_boundary=line(-half),
                is_intersection=info.is_intersection,
                left_mark=info.left_mark,
                right_mark=info.right_mark,
                successors=tuple(ids[n] for n in info.successors),
                predecessors=tuple(ids[p] for p, pi in self.lanes.items() if index in pi.successors),
                left_neighbor=None if info.left is None else ids[info.left],
                right_neighbor=None if info.right is None else ids[info.right],
            )
        signals = {
            sig: TrafficSignal(id=sig, governed_lanes=tuple(ids[i] for i in lanes))
            for sig, lanes in self.signals.items()
        }
        return LaneGraph(segments=segments, signals=signals)


class _Builder:
    def __init__(self) -> None:
        self.network = RoadNetwork()
        self.lanes: dict[LaneIndex, LaneInfo] = {}

    def add(self, a: str, b: str, lane: AbstractLane, **info) -> LaneIndex:
        self.network.add_lane(a, b, lane)
        index = (a, b, len(self.network.graph[a][b]) - 1)
        self.lanes[index] = LaneInfo(lane_id=len(self.lanes), **info)
        return index

    def road(
        self,
        a: str,
        b: str,
        starts: list[np.ndarray],
        ends: list[np.ndarray],
        dividers: list[MarkType],
        left_edge: MarkType,
        right_edge: MarkType,
        width: float,
        speed_limit: float,
    ) -> list[LaneIndex]:
        """Straight parallel lanes, leftmost first; ``dividers[i]`` separates lane ``i`` from lane ``i+1``."""
        marks = [left_edge, *dividers, right_edge]
        out = []
        for i, (p0, p1) in enumerate(zip(starts, ends, strict=True)):
            lane = StraightLane(
                p0,
                p1,
                width=width,
                line_types=(_line_type(marks[i]), _line_type(marks[i + 1])),
                speed_limit=speed_limit,
            )
            out.append(self.add(a, b, lane, left_mark=marks[i], right_mark=marks[i + 1]))
        for i in range(len(out) - 1):
            self.lanes[out[i]].right = out[i + 1]
            self.lanes[out[i + 1]].left = out[i]
        return out


def _mark_conflicts(b: _Builder, clearance: float = 2.5) -> None:
    """Connectors from different approaches whose centrelines come within ``clearance`` of each other."""
    conn = [i for i, info in b.lanes.items() if info.is_intersection]
    lines = {}
    for i in conn:
        lane = b.network.get_lane(i)
        s = np.linspace(0.0, lane.length, 30)
        lines[i] = shapely.LineString([lane.position(si, 0.0) for si in s])
    for a in conn:
        for c in conn:
            if a[0] != c[0] and lines[a].distance(lines[c]) < clearance:
                b.lanes[a].conflicts.append(c)


def _rot(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def _arc(center: np.ndarray, start: np.ndarray, end: np.ndarray, turn_left: bool, **kw) -> CircularLane:
    """A quarter-circle connector from ``start`` to ``end`` about ``center`` (highway-env's ``clockwise`` is
    True when the phase increases, i.e. a left turn in this right-handed frame)."""
    radius = float(np.linalg.norm(start - center))
    phi0 = float(np.arctan2(*(start - center)[::-1]))
    phi1 = phi0 + (np.pi / 2 if turn_left else -np.pi / 2)
    lane = CircularLane(center, radius, phi0, phi1, clockwise=turn_left, line_types=(LineType.NONE,) * 2, **kw)
    if np.linalg.norm(lane.position(lane.length, 0) - end) > 1e-6:
        raise AssertionError(f"connector arc does not end at {end}")
    return lane


def four_way_intersection(
    lanes_per_approach: int = 3,
    lane_width: float = 3.5,
    far_length: float = 80.0,
    near_length: float = 40.0,
    exit_length: float = 80.0,
    corner_margin: float = 5.0,
    speed_limit: float = 13.9,
    turn_speed_limit: float = 8.0,
    green_through_s: float = 10.0,
    green_left_s: float = 6.0,
) -> Layout:
    """A signalised four-way intersection, right-hand traffic, centred at the origin.

    Each approach ``c`` (0 south, 1 east, 2 north, 3 west: the side it comes from) has ``lanes_per_approach``
    lanes: a far section with dashed dividers (lane changes allowed) and a near section with solid dividers
    ending at the stop line. Lane 0 (leftmost) turns left only, lanes ``1..L-1`` go straight, and the
    rightmost also turns right. Each side has an exit road of as many lanes. Signals: ``2c`` governs approach
    ``c``'s straight and right connectors, ``2c+1`` its (protected) left turn; four phases: south/north
    through, south/north left, east/west through, east/west left. No right turn on red.
    """
    n = lanes_per_approach
    if n < 2:
        raise ValueError("four_way_intersection: needs at least 2 lanes per approach")
    w = lane_width
    half = n * w + corner_margin  # half-size of the intersection box; the stop lines lie on its sides
    xs = [(i + 0.5) * w for i in range(n)]  # canonical approach (from the south, heading north), leftmost first
    b = _Builder()
    dashed = [MarkType.DASHED_WHITE] * (n - 1)
    solid = [MarkType.SOLID_WHITE] * (n - 1)
    far, near, exits = {}, {}, {}
    for side in range(4):
        rot = _rot(side * np.pi / 2)

        def pts(y: float, rot: np.ndarray = rot, sign: float = 1.0) -> list[np.ndarray]:
            return [rot @ np.array([sign * x, y]) for x in xs]

        y0, y1, y2 = -half - near_length - far_length, -half - near_length, -half
        args = dict(left_edge=MarkType.DOUBLE_SOLID_YELLOW, right_edge=MarkType.SOLID_WHITE, width=w)
        far[side] = b.road(f"a{side}", f"b{side}", pts(y0), pts(y1), dashed, speed_limit=speed_limit, **args)
        near[side] = b.road(f"b{side}", f"s{side}", pts(y1), pts(y2), solid, speed_limit=speed_limit, **args)
        # the exit towards this side: the canonical northbound exit turned by (side - 2) quarter turns
        rot_exit = _rot((side - 2) * np.pi / 2)
        exits[side] = b.road(
            f"x{side}",
            f"z{side}",
            [rot_exit @ np.array([x, half]) for x in xs],
            [rot_exit @ np.array([x, half + exit_length]) for x in xs],
            dashed,
            speed_limit=speed_limit,
            **args,
        )
        for i in range(n):
            b.lanes[far[side][i]].successors.append(near[side][i])
            b.lanes[near[side][i]].stop_line = True
            b.lanes[far[side][i]].approach = b.lanes[near[side][i]].approach = True
    signals: dict[int, list[LaneIndex]] = {s: [] for s in range(8)}
    for c in range(4):
        rot = _rot(c * np.pi / 2)
        left_exit, straight_exit, right_exit = (c + 3) % 4, (c + 2) % 4, (c + 1) % 4
        start = [rot @ np.array([x, -half]) for x in xs]
        conn_args = dict(is_intersection=True)
        # left: from lane 0 into the left exit's lane 0, about the corner (-half, -half)
        lane = _arc(
            rot @ np.array([-half, -half]),
            start[0],
            rot @ np.array([-half, xs[0]]),
            True,
            width=w,
            speed_limit=turn_speed_limit,
        )
        idx = b.add(f"s{c}", f"x{left_exit}", lane, movement="left", signal=2 * c + 1, is_intersection=True)
        b.lanes[near[c][0]].successors.append(idx)
        b.lanes[idx].successors.append(exits[left_exit][0])
        signals[2 * c + 1].append(idx)
        for i in range(1, n):
            lane = StraightLane(
                start[i],
                rot @ np.array([xs[i], half]),
                width=w,
                line_types=(LineType.NONE,) * 2,
                speed_limit=speed_limit,
            )
            idx = b.add(f"s{c}", f"x{straight_exit}", lane, movement="straight", signal=2 * c, **conn_args)
            b.lanes[near[c][i]].successors.append(idx)
            b.lanes[idx].successors.append(exits[straight_exit][i])
            signals[2 * c].append(idx)
        lane = _arc(
            rot @ np.array([half, -half]),
            start[-1],
            rot @ np.array([half, -xs[-1]]),
            False,
            width=w,
            speed_limit=turn_speed_limit,
        )
        idx = b.add(f"s{c}", f"x{right_exit}", lane, movement="right", signal=2 * c, **conn_args)
        b.lanes[near[c][-1]].successors.append(idx)
        b.lanes[idx].successors.append(exits[right_exit][-1])
        signals[2 * c].append(idx)
    _mark_conflicts(b)
    phases = [
        Phase((0, 4), green_through_s),
        Phase((1, 5), green_left_s),
        Phase((2, 6), green_through_s),
        Phase((3, 7), green_left_s),
    ]
    turn_lanes = {"left": (0,), "straight": tuple(range(1, n)), "right": (n - 1,)}
    return Layout(
        name="four_way_intersection",
        network=b.network,
        lanes=b.lanes,
        entries=[lane for side in range(4) for lane in far[side]],
        signals={s: tuple(v) for s, v in signals.items()},
        phases=phases,
        turn_lanes=turn_lanes,
    )


def multi_lane_road(
    rng: np.random.Generator,
    num_lanes: int = 4,
    num_oncoming: int = 2,
    section_lengths: tuple[float, ...] = (120.0, 60.0, 120.0, 60.0, 120.0),
    solid_probability: float = 0.5,
    lane_width: float = 3.5,
    speed_limit: float = 25.0,
) -> Layout:
    """A straight multi-lane road along +x whose dividers mix dashed and solid markings.

    Sections alternate: in the even ones every divider is dashed; in the odd ones each divider is solid with
    ``solid_probability`` (drawn from ``rng``, at least one solid). The oncoming carriageway (``num_oncoming``
    lanes, dashed dividers) lies beyond a double solid yellow centre line.
    """
    b = _Builder()
    x = np.concatenate([[0.0], np.cumsum(section_lengths)])
    ys = [-(i + 0.5) * lane_width for i in range(num_lanes)]
    prev: list[LaneIndex] | None = None
    prev_on: list[LaneIndex] | None = None
    args = dict(
        left_edge=MarkType.DOUBLE_SOLID_YELLOW,
        right_edge=MarkType.SOLID_WHITE,
        width=lane_width,
        speed_limit=speed_limit,
    )
    entries: list[LaneIndex] = []
    for k in range(len(section_lengths)):
        if k % 2 == 0:
            dividers = [MarkType.DASHED_WHITE] * (num_lanes - 1)
        else:
            solid = rng.random(num_lanes - 1) < solid_probability
            solid[rng.integers(num_lanes - 1)] = True
            dividers = [MarkType.SOLID_WHITE if s else MarkType.DASHED_WHITE for s in solid]
        lanes = b.road(
            f"r{k}",
            f"r{k + 1}",
            [np.array([x[k], y]) for y in ys],
            [np.array([x[k + 1], y]) for y in ys],
            dividers,
            **args,
        )
        oncoming = b.road(
            f"q{k + 1}",
            f"q{k}",
            [np.array([x[k + 1], -y]) for y in ys[:num_oncoming]],
            [np.array([x[k], -y]) for y in ys[:num_oncoming]],
            [MarkType.DASHED_WHITE] * (num_oncoming - 1),
            **args,
        )
        if prev is None:
            entries += lanes
        else:
            for a, c in zip(prev, lanes, strict=True):
                b.lanes[a].successors.append(c)
        if prev_on is not None:
            for a, c in zip(oncoming, prev_on, strict=True):
                b.lanes[a].successors.append(c)
        prev, prev_on = lanes, oncoming
        if k == len(section_lengths) - 1:
            entries += oncoming
    return Layout(name="multi_lane_road", network=b.network, lanes=b.lanes, entries=entries)
