"""Traffic statistics (rl_prior.data.traffic_stats): each feature on hand-built tracks with a closed-form
answer, W1 of known distributions, and the real AV2 samples."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rl_prior import keys
from rl_prior.actions import MOVING_ACTIONS
from rl_prior.data import SampleConfig, ScenarioSource, build_samples, load_all
from rl_prior.data.scenario import SIGNAL_CODE, ActorType, Scenario
from rl_prior.data.traffic_stats import (
    PREDICTED,
    TrafficStatsConfig,
    distances,
    junction_distance,
    lanes_ahead,
    mean_normalised_w1,
    reference_scale,
    summarize,
    traffic_features,
)
from rl_prior.maps.lane_graph import LaneGraph, LaneType, SignalState
from tests.hand_maps import four_way_intersection, lane, straight_road

DT = 0.1
T = 110  # the AV2 length: prediction times 19, 29, ..., 59 (5 per track)
TIMES = np.arange(T) * DT
PREDICTION_TIMES = 5


def scenario(
    positions: np.ndarray,
    headings: np.ndarray,
    speeds: np.ndarray,
    graph: LaneGraph,
    types: list[ActorType] | None = None,
    signal_states: dict[int, np.ndarray] | None = None,
) -> Scenario:
    """Tracks ``[A, T, 2]`` logged at every step, velocity along the heading."""
    a = len(positions)
    velocities = speeds[..., None] * np.stack([np.cos(headings), np.sin(headings)], -1)
    return Scenario(
        scenario_id="hand",
        source="hand",
        city="",
        dt=DT,
        track_ids=[str(i) for i in range(a)],
        actor_types=np.array(types or [ActorType.VEHICLE] * a, dtype=np.int8),
        positions=positions,
        headings=headings,
        velocities=velocities,
        box_sizes=np.tile([4.5, 2.0], (a, 1)),
        valid=np.ones((a, T), dtype=bool),
        sdv_index=0,
        lane_graph=graph,
        signal_states=signal_states or {},
    )


def test_constant_acceleration_on_a_lane_with_a_known_offset():
    v0, a, y = 5.0, 1.0, 0.5  # m/s, m/s^2, m left of the lane centerline (the lane runs along +x at y = 0)
    x = v0 * TIMES + 0.5 * a * TIMES**2
    s = scenario(np.stack([x, np.full(T, y)], -1)[None], np.zeros((1, T)), (v0 + a * TIMES)[None], straight_road(30))
    f = traffic_features([s])
    v = f.values["vehicle"]
    assert f.counts["vehicle"]["moving"] == f.counts["vehicle"]["actor_samples"] == PREDICTION_TIMES
    np.testing.assert_allclose(v["speed"], v0 + a * DT * np.array([19, 29, 39, 49, 59]))
    for tau in (1, 3, 5):
        np.testing.assert_allclose(v[f"speed_change_{tau}s"], a * tau)
    # given the speed: 6.9, 7.9, 8.9 m/s in the 3-9 band, 9.9 and 10.9 in the 9+ band, none under 3
    np.testing.assert_allclose(v["speed_change_signed_3-9mps"], [a * 5] * 3)
    np.testing.assert_allclose(v["speed_change_signed_9+mps"], [a * 5] * 2)
    assert len(v["speed_change_signed_0-3mps"]) == 0
    with pytest.raises(ValueError, match="speed_bands_mps"):
        TrafficStatsConfig(speed_bands_mps=(9.0, 3.0))
    assert len(v["accel_lon"]) == PREDICTION_TIMES * 51  # every step of the 5 s future
    np.testing.assert_allclose(v["accel_lon"], a, atol=1e-9)
    np.testing.assert_allclose(v["jerk"], 0.0, atol=1e-9)
    np.testing.assert_allclose(v["yaw_rate"], 0.0, atol=1e-12)
    np.testing.assert_allclose(v["lateral_offset"], y)
    assert len(v["time_headway"]) == 0 and f.counts["vehicle"]["with_leader"] == 0  # alone on the road
    assert v["turn_left"].sum() == v["turn_right"].sum() == 0
    assert "stopped_at_red" not in v  # no signal states: n.a., not 0
    assert f.values[PREDICTED]["speed"].tolist() == v["speed"].tolist()
    assert f.counts["bus"]["actor_samples"] == 0 and len(f.values["bus"]["speed"]) == 0


def test_constant_jerk_and_a_right_hand_offset():
    j = 0.6  # m/s^3 from rest: speed j t^2 / 2
    x = j * TIMES**3 / 6
    s = scenario(
        np.stack([x, np.full(T, -0.8)], -1)[None], np.zeros((1, T)), (j * TIMES**2 / 2)[None], straight_road(30)
    )
    v = traffic_features([s]).values["vehicle"]
    np.testing.assert_allclose(v["jerk"], j, rtol=1e-9)
    np.testing.assert_allclose(v["lateral_offset"], -0.8)  # right of the direction of travel: negative


def test_constant_yaw_rate_circle_off_the_map():
    radius, speed = 20.0, 5.0
    omega = speed / radius  # rad/s, counter-clockwise
    theta = omega * TIMES
    positions = radius * np.stack([np.cos(theta), np.sin(theta)], -1)
    heading = np.angle(np.exp(1j * (theta + np.pi / 2)))  # wrapped to (-pi, pi], as a log stores it
    far_road = LaneGraph(segments={1: lane(1, (0, 1000), (100, 1000))})
    f = traffic_features([scenario(positions[None], heading[None], np.full((1, T), speed), far_road)])
    v = f.values["vehicle"]
    np.testing.assert_allclose(v["yaw_rate"], omega, rtol=1e-9)
    np.testing.assert_allclose(v["accel_lon"], 0.0, atol=1e-12)
    np.testing.assert_allclose(v["speed_change_5s"], 0.0, atol=1e-12)
    assert v["turn_left"].tolist() == [1.0] * PREDICTION_TIMES  # 1.25 rad in 5 s, more than 30 degrees
    assert v["turn_right"].sum() == 0
    assert len(v["lateral_offset"]) == 0 and f.counts["vehicle"]["off_map"] == PREDICTION_TIMES


def test_leader_at_a_known_gap():
    speed, ahead = 10.0, 30.0  # m/s both, m centre to centre: the gap is 30 - 4.5 = 25.5 m
    x = speed * TIMES
    positions = np.stack([np.stack([x, np.zeros(T)], -1), np.stack([x + ahead, np.zeros(T)], -1)])
    s = scenario(positions, np.zeros((2, T)), np.full((2, T), speed), straight_road(30))
    f = traffic_features([s])
    np.testing.assert_allclose(f.values["vehicle"]["time_headway"], (ahead - 4.5) / speed)  # the follower only
    assert f.counts["vehicle"]["with_leader"] == PREDICTION_TIMES
    # a leader beyond the range is no leader
    far = traffic_features([s], TrafficStatsConfig(headway_range_m=ahead - 1))
    assert len(far.values["vehicle"]["time_headway"]) == 0


def test_lanes_ahead_follow_successors_up_to_the_range():
    graph = straight_road(10, segment_length=10.0)  # lanes 1..10, each 10 m, the next its successor
    assert lanes_ahead(graph, 1, 3.0, 25.0) == pytest.approx({1: -3.0, 2: 7.0, 3: 17.0})


def test_junction_distance_along_the_lanes_censored_at_the_range_unknown_at_the_map_edge():
    graph, _ = four_way_intersection({})  # approach 1 is 50 m long, its connectors are the junction
    assert junction_distance(graph, 1, 20.0, 250.0) == pytest.approx(30.0)  # 30 m to the approach's end
    assert junction_distance(graph, 2, 3.0, 250.0) == 0.0  # on a connector: in the junction
    assert junction_distance(graph, 1, 20.0, 25.0) == 25.0  # farther than the range: censored at it
    assert junction_distance(graph, 100, 5.0, 250.0) is None  # an exit ending on the map's edge: unknown
    road = straight_road(10, segment_length=10.0)  # 100 m, no junction
    assert junction_distance(road, 1, 0.0, 50.0) == 50.0  # the road goes on past the range
    assert junction_distance(road, 1, 0.0, 150.0) is None  # it ends first


def test_junction_distance_feature_and_its_unknown_count():
    graph, _ = four_way_intersection({})
    # a car on approach 0 (from the west, heading +x at y = -half lane) at 2 m/s: 60 m from the centre at t = 0
    x = -60.0 + 2.0 * TIMES
    positions = np.stack([x, np.full(T, -1.75)], -1)[None]
    f = traffic_features([scenario(positions, np.zeros((1, T)), np.full((1, T), 2.0), graph)])
    v = f.values["vehicle"]
    t0 = np.array([19, 29, 39, 49, 59]) * DT
    np.testing.assert_allclose(v["junction_distance"], 50.0 - 2.0 * t0, atol=1e-6)  # to x = -10
    assert f.counts["vehicle"]["junction_unknown"] == 0
    # on the exit (x > 10) the way ahead ends on the map's edge before the range: no value, counted
    exit_positions = np.stack([15.0 + 2.0 * TIMES, np.full(T, -1.75)], -1)[None]
    f = traffic_features([scenario(exit_positions, np.zeros((1, T)), np.full((1, T), 2.0), graph)])
    assert len(f.values["vehicle"]["junction_distance"]) == 0
    assert f.counts["vehicle"]["junction_unknown"] == PREDICTION_TIMES


@pytest.mark.parametrize(("state", "expected"), [(SignalState.RED, 1.0), (SignalState.GREEN, 0.0)])
def test_stopped_at_a_red_light(state, expected):
    graph, _ = four_way_intersection({})
    # stopped 5 m before the stop line of the approach from the west (lane 1, y = -1.75); signal 0 governs
    # its connectors into the junction
    positions = np.tile([-15.0, -1.75], (1, T, 1))
    signals = {k: np.full(T, SIGNAL_CODE[state if k == 0 else SignalState.GREEN], dtype=np.int8) for k in range(4)}
    s = scenario(positions, np.zeros((1, T)), np.zeros((1, T)), graph, signal_states=signals)
    f = traffic_features([s])
    assert f.counts["vehicle"]["moving"] == 0  # stationary, yet counted in the share stopped at a red light
    assert f.values["vehicle"]["stopped_at_red"].tolist() == [expected] * PREDICTION_TIMES
    assert f.counts["all"] == {"scenarios": 1, "scenarios_with_signals": 1}


def test_a_cyclist_is_placed_on_its_bike_lane():
    bike = replace(lane(2, (0, -3.5), (300, -3.5)), lane_type=LaneType.BIKE)  # beside a vehicle lane at y = 0
    graph = LaneGraph(segments={1: lane(1, (0, 0), (300, 0)), 2: bike})
    x = 5.0 * TIMES
    s = scenario(
        np.stack([x, np.full(T, -3.3)], -1)[None], np.zeros((1, T)), np.full((1, T), 5.0), graph, [ActorType.CYCLIST]
    )
    np.testing.assert_allclose(traffic_features([s]).values["cyclist"]["lateral_offset"], 0.2)


def test_pedestrians_have_no_lane_features():
    x = 1.2 * TIMES
    s = scenario(
        np.stack([x, np.zeros(T)], -1)[None],
        np.zeros((1, T)),
        np.full((1, T), 1.2),
        straight_road(30),
        [ActorType.PEDESTRIAN],
    )
    f = traffic_features([s])
    assert len(f.values["pedestrian"]["speed"]) == PREDICTION_TIMES
    assert len(f.values["pedestrian"]["lateral_offset"]) == 0
    assert len(f.values[PREDICTED]["speed"]) == 0  # pedestrians are not predicted


def test_w1_of_known_distributions():
    x = np.linspace(0.0, 1.0, 101)  # IQR 0.5
    d = distances({"speed": x}, {"speed": x + 0.3, "jerk": x})
    assert list(d) == ["speed"]  # only features both sides have
    assert d["speed"].w1 == pytest.approx(0.3)
    assert d["speed"].scale == pytest.approx(0.5)
    assert d["speed"].normalised == pytest.approx(0.6)
    # shares: W1 is the difference of the shares; a 10 % share has IQR 0, so its std sqrt(0.1 * 0.9) = 0.3
    ref, other = np.array([1.0] + [0.0] * 9), np.array([1.0] * 4 + [0.0] * 6)
    share = distances({"turn_left": ref}, {"turn_left": other})["turn_left"]
    assert share.w1 == pytest.approx(0.3)
    assert reference_scale(ref) == pytest.approx(0.3)
    assert share.normalised == pytest.approx(1.0)
    assert mean_normalised_w1({**d, **{"turn_left": share}}) == pytest.approx(0.8)
    assert mean_normalised_w1({**d, **{"turn_left": share}}, ["turn_left", "jerk"]) == pytest.approx(1.0)
    constant = distances({"lateral_offset": np.zeros(5)}, {"lateral_offset": np.ones(5)})["lateral_offset"]
    assert constant.w1 == pytest.approx(1.0) and np.isnan(constant.normalised)  # no scale to divide by


def test_summary():
    s = summarize(np.arange(11.0))
    assert (s.count, s.mean, s.p10, s.p50, s.p90) == (11, 5.0, 1.0, 5.0, 9.0)
    assert summarize(np.zeros(0)).count == 0


def test_bad_config_is_named():
    with pytest.raises(ValueError, match="speed_change_s: 6.0 s"):
        TrafficStatsConfig(speed_change_s=(1.0, 6.0))


@pytest.mark.av2
def test_av2_features_are_finite_and_count_the_moving_vehicles(av2_root):
    scenes, failures = load_all(ScenarioSource(kind="av2_forecasting", root=str(av2_root)))
    assert not failures
    f = traffic_features(scenes)
    predicted = f.values[PREDICTED]
    for name, values in predicted.items():
        assert np.isfinite(values).all(), name
    assert "stopped_at_red" not in predicted  # AV2 logs no signal states
    # the moving vehicles the sample builder labels, with the whole 5 s future logged
    moving = 0
    for s in scenes:
        td, _ = build_samples(s, SampleConfig())
        if td is None:
            continue
        rows, t0 = td[keys.TRACK_INDEX].numpy(), td[keys.TIME_INDEX].numpy()
        full = np.array([s.valid[r, t : t + 51].all() for r, t in zip(rows, t0, strict=True)])
        labels = td[keys.ACTION_LABEL].numpy()
        moving += int((full & np.isin(labels, [int(a) for a in MOVING_ACTIONS])).sum())
    assert moving > 0
    assert f.counts[PREDICTED]["moving"] == moving == len(predicted["speed"])
    assert len(predicted["accel_lon"]) == 51 * moving
    assert len(predicted["lateral_offset"]) == moving - f.counts[PREDICTED]["off_map"]
