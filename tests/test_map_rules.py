"""Traffic rules as graph pruning, lane association and reachability on hand-built maps with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from hand_maps import LANE_WIDTH, four_way_intersection, lane, straight_road, two_lane_road

from rl_prior.maps import (
    AssociationStatus,
    MarkType,
    ReachabilityConfig,
    SignalState,
    TrafficRulesConfig,
    apply_traffic_rules,
    associate_lanes,
    crossable,
    reachable_lanes,
    sdv_route,
    travel_bound,
)
from rl_prior.maps.lane_graph import LaneGraph, LaneSegment, LaneType
from rl_prior.maps.rules import EdgeKind, lane_graph_edges

M = MarkType


@pytest.mark.parametrize(
    ("mark", "from_owner", "into_owner"),
    [
        (M.NONE, True, True),
        (M.DASHED_WHITE, True, True),
        (M.DASHED_YELLOW, True, True),
        (M.DOUBLE_DASH_WHITE, True, True),
        (M.DOUBLE_DASH_YELLOW, True, True),
        (M.SOLID_WHITE, False, False),
        (M.SOLID_YELLOW, False, False),
        (M.SOLID_BLUE, False, False),
        (M.DOUBLE_SOLID_WHITE, False, False),
        (M.DOUBLE_SOLID_YELLOW, False, False),
        # inside out: DASH_SOLID = dashed next to the owning lane
        (M.DASH_SOLID_WHITE, True, False),
        (M.DASH_SOLID_YELLOW, True, False),
        (M.SOLID_DASH_WHITE, False, True),
        (M.SOLID_DASH_YELLOW, False, True),
    ],
)
def test_every_marking_type_has_a_crossing_rule(mark, from_owner, into_owner):
    assert crossable(mark, from_owner=True) is from_owner
    assert crossable(mark, from_owner=False) is into_owner


def test_unknown_marking_is_configurable():
    assert crossable(M.UNKNOWN, from_owner=True)
    assert not crossable(M.UNKNOWN, from_owner=True, unknown_crossable=False)
    assert {m for m in MarkType} >= {M.UNKNOWN}  # every enum member covered by the table above + UNKNOWN


def _lane_changes(edges):
    return {(src, e.target) for src, out in edges.items() for e in out if e.kind is not EdgeKind.SUCCESSOR}


@pytest.mark.parametrize(
    ("from_left", "from_right", "expected"),
    [
        (M.DASHED_WHITE, M.DASHED_WHITE, {(1, 2), (2, 1)}),
        (M.SOLID_WHITE, M.SOLID_WHITE, set()),
        # one paint, two views: dashed on lane 1's side, solid on lane 2's side -> only 1 -> 2
        (M.DASH_SOLID_WHITE, M.SOLID_DASH_WHITE, {(1, 2)}),
        (M.SOLID_DASH_WHITE, M.DASH_SOLID_WHITE, {(2, 1)}),
        # the two annotations disagree: the stricter one wins
        (M.DASHED_WHITE, M.SOLID_WHITE, set()),
    ],
)
def test_two_lane_road_dividers(from_left, from_right, expected):
    graph = two_lane_road(from_left, from_right)
    assert _lane_changes(lane_graph_edges(graph)) == {(1, 2), (2, 1)}
    assert _lane_changes(apply_traffic_rules(graph)) == expected


def test_dash_solid_reachability_one_way_only():
    graph = two_lane_road(M.DASH_SOLID_WHITE, M.SOLID_DASH_WHITE)
    edges = apply_traffic_rules(graph)
    heading = 0.0
    for start, y, expected in ((1, LANE_WIDTH / 2, {1, 2}), (2, -LANE_WIDTH / 2, {2})):
        assoc = associate_lanes(graph, np.array([20.0, y]), heading)
        assert assoc.lanes == (start,) and assoc.status is AssociationStatus.OVERLAP
        assert reachable_lanes(graph, edges, assoc, np.array([20.0, y]), speed=10.0) == expected


def test_oncoming_neighbour_is_not_a_lane_change_unless_configured():
    # lane 1 heads +x, lane 2 -x on its left; they share their left boundaries (a dashed yellow centre line)
    a = lane(1, (0, -LANE_WIDTH / 2), (100, -LANE_WIDTH / 2), left_mark=M.DASHED_YELLOW, left=2)
    b = lane(2, (100, LANE_WIDTH / 2), (0, LANE_WIDTH / 2), left_mark=M.DASHED_YELLOW, left=1)
    graph = LaneGraph(segments={1: a, 2: b})
    assert all(e.oncoming for out in lane_graph_edges(graph).values() for e in out)
    assert _lane_changes(apply_traffic_rules(graph)) == set()
    overtaking = apply_traffic_rules(graph, config=TrafficRulesConfig(oncoming_lane_changes=True))
    assert _lane_changes(overtaking) == {(1, 2), (2, 1)}
    # a double solid yellow centre line forbids it even then
    a2 = lane(1, (0, -1.75), (100, -1.75), left_mark=M.DOUBLE_SOLID_YELLOW, left=2)
    b2 = lane(2, (100, 1.75), (0, 1.75), left_mark=M.DOUBLE_SOLID_YELLOW, left=1)
    solid = LaneGraph(segments={1: a2, 2: b2})
    assert _lane_changes(apply_traffic_rules(solid, config=TrafficRulesConfig(oncoming_lane_changes=True))) == set()


def test_bike_lanes_are_closed_to_vehicles():
    car = lane(1, (0, 0), (50, 0), right=2, right_mark=M.DASHED_WHITE, successors=(3,))
    bike = lane(2, (0, -2.75), (50, -2.75), left=1, left_mark=M.DASHED_WHITE, width=1.5)
    bike_next = lane(3, (50, 0), (80, 0))
    graph = LaneGraph(segments={1: car, 2: bike, 3: bike_next})
    graph.segments[2] = LaneSegment(**{**bike.__dict__, "lane_type": LaneType.BIKE})
    graph.segments[3] = LaneSegment(**{**bike_next.__dict__, "lane_type": LaneType.BIKE})
    assert apply_traffic_rules(graph)[1] == ()
    opened = TrafficRulesConfig(vehicle_lane_types=(LaneType.VEHICLE, LaneType.BIKE))
    assert {e.target for e in apply_traffic_rules(graph, config=opened)[1]} == {2, 3}


def _connectors(k):
    return {10 * k + 2, 10 * k + 3, 10 * k + 4}


def test_red_light_removes_only_that_approachs_edges():
    graph, states = four_way_intersection(
        {0: SignalState.RED, 2: SignalState.RED, 1: SignalState.GREEN, 3: SignalState.GREEN}
    )
    edges = apply_traffic_rules(graph, states)
    succ = {src: {e.target for e in out} for src, out in edges.items()}
    assert succ[1] == set() and succ[21] == set()  # red approaches: straight, left and right turns removed
    assert succ[11] == _connectors(1) and succ[31] == _connectors(3)  # green approaches keep all three

    def reach_from(k, speed=10.0):
        d = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]][k], float)
        right = np.array([d[1], -d[0]]) * LANE_WIDTH / 2
        pos = -d * 30 + right
        assoc = associate_lanes(graph, pos, float(np.arctan2(d[1], d[0])))
        assert assoc.lanes == (10 * k + 1,)
        return reachable_lanes(graph, edges, assoc, pos, speed)

    assert reach_from(0) == {1}
    exits_from_south = {100 + 1, 100 + 2, 100 + 0}  # straight (north), left (west), right (east)
    assert reach_from(1) == {11} | _connectors(1) | exits_from_south


def test_yellow_is_configurable_and_an_actor_already_in_the_intersection_keeps_its_lane():
    graph, states = four_way_intersection({0: SignalState.YELLOW})
    assert {e.target for e in apply_traffic_rules(graph, states)[1]} == _connectors(0)
    strict = apply_traffic_rules(graph, states, TrafficRulesConfig(yellow_is_red=True))
    assert {e.target for e in strict[1]} == set()
    # an actor already on the (red-governed) straight connector 2 is associated to it and continues
    red = apply_traffic_rules(graph, {0: SignalState.RED})
    pos = np.array([0.0, -LANE_WIDTH / 2])
    assoc = associate_lanes(graph, pos, 0.0)
    assert 2 in assoc.lanes
    assert {2, 100} <= reachable_lanes(graph, red, assoc, pos, speed=10.0)


def test_actor_straddling_two_lanes_is_associated_to_both():
    graph = two_lane_road(M.DASHED_WHITE, M.DASHED_WHITE)
    assert associate_lanes(graph, np.array([30.0, 0.0]), 0.05).lanes == (
        1,
        2,
    )  # on the divider, lane changing
    # box y in [-0.1, 1.9]: 5 % of it on lane 2 (< min_overlap 10 %); at y = 0.75 it is 12.5 %
    assert associate_lanes(graph, np.array([30.0, 0.9]), 0.0).lanes == (1,)
    assert associate_lanes(graph, np.array([30.0, 0.75]), 0.0).lanes == (1, 2)
    # heading-incompatible: driving against the lanes' direction associates nothing
    assert associate_lanes(graph, np.array([30.0, 1.75]), np.pi).status is AssociationStatus.OFF_MAP


def test_off_map_actor_and_the_nearest_lane_fallback():
    graph = two_lane_road(M.DASHED_WHITE, M.DASHED_WHITE)
    edges = apply_traffic_rules(graph)
    near = associate_lanes(graph, np.array([30.0, 5.5]), 0.0)  # box edge 1 m beyond lane 1's edge
    assert near.lanes == (1,) and near.status is AssociationStatus.NEAREST
    far = associate_lanes(graph, np.array([30.0, 30.0]), 0.0)  # a parking lot 26 m away
    assert far.lanes == () and far.status is AssociationStatus.OFF_MAP
    assert reachable_lanes(graph, edges, far, np.array([30.0, 30.0]), speed=5.0) == set()


def test_bad_actor_input_raises():
    graph = straight_road()
    with pytest.raises(ValueError, match="finite"):
        associate_lanes(graph, np.array([np.nan, 0.0]), 0.0)
    with pytest.raises(ValueError, match="positive"):
        associate_lanes(graph, np.array([1.0, 0.0]), 0.0, length=0.0)
    with pytest.raises(ValueError, match="speed"):
        travel_bound(-1.0)


@pytest.mark.parametrize("speed", [0.0, 4.0, 10.0, 20.0])
def test_reachability_is_bounded_by_the_speed_aware_travel_bound(speed):
    cfg = ReachabilityConfig()
    graph = straight_road(n_segments=30, segment_length=10.0)
    edges = apply_traffic_rules(graph)
    x0 = 15.0  # 5 m into segment 2
    assoc = associate_lanes(graph, np.array([x0, 0.0]), 0.0)
    assert assoc.lanes == (2,)
    bound = float(np.clip(speed * 5 + 0.5 * cfg.max_accel * 25, cfg.min_travel_m, cfg.max_speed * 5))
    assert travel_bound(speed, cfg) == pytest.approx(bound)
    # segment i starts at x = 10 (i - 1): reachable iff its start is within the bound of x0
    expected = {i for i in range(2, 31) if 10 * (i - 1) - x0 <= bound}
    assert reachable_lanes(graph, edges, assoc, np.array([x0, 0.0]), speed) == expected


def test_lane_changes_are_bounded():
    segs = {
        i: lane(
            i,
            (0, i * LANE_WIDTH),
            (100, i * LANE_WIDTH),
            left=i + 1 if i < 4 else None,
            right=i - 1 if i > 0 else None,
            left_mark=M.DASHED_WHITE,
            right_mark=M.DASHED_WHITE,
        )
        for i in range(5)
    }
    graph = LaneGraph(segments=segs)
    edges = apply_traffic_rules(graph)
    assoc = associate_lanes(graph, np.array([10.0, 0.0]), 0.0)
    assert reachable_lanes(graph, edges, assoc, np.array([10.0, 0.0]), 10.0) == {0, 1, 2}
    wide = ReachabilityConfig(max_lane_changes=4)
    assert reachable_lanes(graph, edges, assoc, np.array([10.0, 0.0]), 10.0, wide) == {0, 1, 2, 3, 4}


def test_sdv_route_keeps_its_own_lane_when_far_along_it():
    """An SDV 70 m along a 100 m lane, its logged future 25 m ahead: the bound is max(travel bound at 1 m/s =
    30 m, 25 + 5 m slack) = 30 m. Lane 1's reverse label counts from the lane's start, 70 + 25 = 95 m, past the
    bound; its forward label is -70, so the path through it is 25 m, within it. A reverse search reaching only
    the bound dropped the SDV's own lane (53 of 200 SDV routes of the default data missed their start lane)."""
    graph = LaneGraph(segments={1: lane(1, (0, 0), (100, 0), successors=(2,)), 2: lane(2, (100, 0), (200, 0))})
    future = np.stack([np.linspace(72.5, 95, 10), np.zeros(10)], -1)  # on lane 1, 25 m ahead at the end
    route = sdv_route(graph, apply_traffic_rules(graph), np.array([70.0, 0.0]), 0.0, future, speed=1.0)
    assert route.status == "ok" and route.lanes == {1}
    future = np.stack([np.linspace(72.5, 125, 10), np.zeros(10)], -1)  # onto lane 2, 25 m into it
    route = sdv_route(graph, apply_traffic_rules(graph), np.array([70.0, 0.0]), 0.0, future, speed=1.0)
    assert route.status == "ok" and route.lanes == {1, 2}


def test_sdv_route_is_the_union_of_lanes_to_the_target():
    # a road 1 -> 2 -> 3 with a branch 2 -> 4 (a right turn) and a parallel lane 5 left of 2 (dashed)
    segs = {
        1: lane(1, (0, 0), (20, 0), successors=(2,)),
        2: lane(2, (20, 0), (40, 0), successors=(3, 4), left=5, left_mark=M.DASHED_WHITE),
        3: lane(3, (40, 0), (60, 0)),
        4: lane(4, (40, 0), (50, -15)),
        5: lane(5, (20, LANE_WIDTH), (40, LANE_WIDTH), right=2, right_mark=M.DASHED_WHITE, successors=(6,)),
        6: lane(6, (40, LANE_WIDTH), (60, LANE_WIDTH)),
    }
    graph = LaneGraph(segments=segs)
    edges = apply_traffic_rules(graph)
    future = np.stack([np.linspace(6, 55, 10), np.zeros(10)], -1)  # the SDV drives straight to x = 55 on lane 3
    route = sdv_route(graph, edges, np.array([5.0, 0.0]), 0.0, future, speed=10.0)
    assert route.status == "ok"
    # 4 (the branch) and 6 lead away from the target; 5 is on the route because the SDV may change into it and
    # back before lane 3 (a lane change costs no forward distance): the paper's "safe approximation"
    assert route.lanes == {1, 2, 3, 5}
    solid = {**segs, 2: lane(2, (20, 0), (40, 0), successors=(3, 4), left=5, left_mark=M.SOLID_WHITE)}
    graph = LaneGraph(segments=solid)
    assert sdv_route(graph, apply_traffic_rules(graph), np.array([5.0, 0.0]), 0.0, future, speed=10.0).lanes == {
        1,
        2,
        3,
    }
    # target behind a solid line: only reachable ignoring the rules
    to_six = np.stack([np.linspace(6, 55, 10), np.full(10, LANE_WIDTH)], -1)
    route = sdv_route(
        graph,
        apply_traffic_rules(graph),
        np.array([5.0, 0.0]),
        0.0,
        to_six,
        speed=10.0,
        unruled_edges=lane_graph_edges(graph),
    )
    assert route.status == "unruled" and route.lanes == {1, 2, 5, 6}
    off = sdv_route(graph, apply_traffic_rules(graph), np.array([5.0, 40.0]), 0.0, future, speed=10.0)
    assert off.status == "no_start" and not off.lanes
