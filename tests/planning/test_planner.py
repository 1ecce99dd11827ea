"""The planner and the open-loop metrics on hand-made scenes whose safe plan is obvious."""

from __future__ import annotations

import math

import numpy as np
import torch
from hand_maps import LANE_WIDTH, four_way_intersection, two_lane_road

from rl_prior.data.scenario import SIGNAL_CODE
from rl_prior.maps.lane_graph import SignalState
from rl_prior.planning import Obstacles, plan_scene, scene_from_scenario
from rl_prior.planning.costs import COST_TERMS, CostWeights, first_collision_step
from rl_prior.planning.kinematics import headings_along
from rl_prior.planning.metrics import CollisionKind, collision_events, plan_metrics
from rl_prior.planning.planner import choose

from .scenes import STEPS, constant_velocity_scenario

T0 = 20
NO_FORECAST = (torch.zeros(0, dtype=torch.long), torch.zeros(50, 0, 11, 2), torch.zeros(0, 3))


def road_scene(blockers: list[tuple[float, float]], divider: str = "DASHED_WHITE"):
    """Two lanes along +x (lane 1 left at y = +1.75, lane 2 right at y = -1.75, 200 m) with ``divider``
    between them; the SDV drives lane 2 at 10 m/s from x = 10; ``blockers`` are stopped cars at (x, y)."""
    graph = two_lane_road(divider, divider, length=200.0)
    tracks = [((10.0 - 10.0 * T0 * 0.1, -LANE_WIDTH / 2), 0.0, 10.0)] + [((x, y), 0.0, 0.0) for x, y in blockers]
    return scene_from_scenario(constant_velocity_scenario(graph, tracks, route=(2,)), T0)


def test_the_planner_changes_lane_around_a_stopped_car() -> None:
    scene = road_scene([(45.0, -LANE_WIDTH / 2)])
    assert abs(scene.d0) < 1e-6 and scene.sdv_speed == 10.0
    plan = plan_scene(scene, Obstacles.from_forecasts(scene, *NO_FORECAST))
    keep_lane = int(torch.nonzero((plan.proposals.target_offset == 0) & (plan.proposals.target_speed >= 10)).min())
    assert plan.terms[keep_lane, 0] == 1.0  # driving on hits the car
    assert plan.chosen_terms()["collision"] == 0.0
    assert float(plan.proposals.target_offset[plan.chosen]) == LANE_WIDTH  # into the free left lane
    metrics = plan_metrics(scene, plan.xy, plan.heading)
    assert metrics["collision"] == 0.0 and metrics["progress_5s"] > 40.0


def test_the_planner_does_not_cross_a_solid_line_around_a_stopped_car() -> None:
    scene = road_scene([(45.0, -LANE_WIDTH / 2)], divider="SOLID_WHITE")
    plan = plan_scene(scene, Obstacles.from_forecasts(scene, *NO_FORECAST))
    assert plan.chosen_terms()["collision"] == 0.0 and plan.chosen_terms()["solid_line"] == 0.0
    assert float(plan.proposals.d[plan.chosen].abs().max()) < 1.0
    assert float((plan.xy[:, 0] + scene.sdv_size[0] / 2).max()) < 45.0 - 4.5 / 2  # it stops behind the car
    lane_change = plan.proposals.target_offset == LANE_WIDTH
    solid = COST_TERMS.index("solid_line")
    assert bool((plan.terms[lane_change, solid] == 1.0).all())  # every move into the left lane crosses the line


def test_the_planner_stops_when_both_lanes_are_blocked() -> None:
    scene = road_scene([(45.0, -LANE_WIDTH / 2), (45.0, LANE_WIDTH / 2)])
    plan = plan_scene(scene, Obstacles.from_forecasts(scene, *NO_FORECAST))
    assert plan.chosen_terms()["collision"] == 0.0
    front = plan.xy[:, 0] + scene.sdv_size[0] / 2
    assert float(front.max()) < 45.0 - 4.5 / 2  # stops short of the cars' rear


def test_when_every_proposal_collides_the_latest_collision_wins_not_the_boldest() -> None:
    """Both lanes blocked 10 m ahead of the SDV's front at 10 m/s: no proposal stops in time (11 m at 4.5
    m/s^2), so each costs one collision and the weighted total alone would drive the boldest into the cars;
    the planner brakes instead, on a proposal whose first collision is the latest."""
    scene = road_scene([(24.5, -LANE_WIDTH / 2), (24.5, LANE_WIDTH / 2)])
    plan = plan_scene(scene, Obstacles.from_forecasts(scene, *NO_FORECAST))
    collision = plan.terms[:, COST_TERMS.index("collision")]
    assert bool((collision >= 1.0).all())
    assert float(plan.first_collision[plan.chosen]) == float(plan.first_collision.max())
    _, boldest = choose(plan.terms, CostWeights())  # the total alone
    assert float(plan.first_collision[boldest]) < float(plan.first_collision[plan.chosen])
    progress = plan.proposals.s[:, -1] - plan.proposals.s[:, 0]
    assert float(progress[plan.chosen]) < float(progress[boldest])


def test_first_collision_step_is_the_expected_first_hit_over_samples() -> None:
    """Two proposals, two samples, three actors (the third a follower, not counted), five steps: proposal 0
    hits actor 0 at t = 3 and 2 in sample 0 (first: 2) and nothing counted in sample 1 (the follower at 1,
    a t = 0 overlap), so (2 + 5) / 2; proposal 1 hits actor 1 at t = 4 in both samples."""
    p = torch.tensor([0, 0, 0, 0, 1, 1])
    s = torch.tensor([0, 0, 1, 1, 0, 1])
    a = torch.tensor([0, 0, 2, 1, 1, 1])
    t = torch.tensor([3, 2, 1, 0, 4, 4])
    counted = torch.tensor([True, True, False])
    first = first_collision_step((p, s, a, t), 2, 2, counted, 5)
    assert first.tolist() == [3.5, 4.0]


def test_forecast_samples_are_avoided_in_expectation() -> None:
    """A car in the left lane forecast (by its samples) to stop in the SDV's lane ahead: half the samples
    cut in, so driving on costs 0.5 expected collisions and the plan avoids them."""
    graph = two_lane_road("DASHED_WHITE", "DASHED_WHITE", length=200.0)
    tracks = [((10.0 - 10.0 * T0 * 0.1, -LANE_WIDTH / 2), 0.0, 10.0), ((30.0, LANE_WIDTH / 2), 0.0, 0.0)]
    scene = scene_from_scenario(constant_velocity_scenario(graph, tracks, route=(2,)), T0)
    samples = torch.zeros(50, 1, 11, 2)
    samples[:25, 0, 2:, 1] = -LANE_WIDTH  # in the cut-in samples it is in the SDV's lane from 1 s on
    pose = torch.tensor([[30.0, LANE_WIDTH / 2, 0.0]])
    obstacles = Obstacles.from_forecasts(scene, torch.tensor([1]), samples, pose)
    assert obstacles.forecast.tolist() == [True]
    plan = plan_scene(scene, obstacles)
    keep_lane = int(torch.nonzero((plan.proposals.target_offset == 0) & (plan.proposals.target_speed >= 10)).min())
    assert math.isclose(float(plan.terms[keep_lane, 0]), 0.5)
    assert plan.chosen_terms()["collision"] == 0.0


def test_the_planner_stops_at_a_red_light_and_goes_on_green() -> None:
    for state, stops in ((SignalState.RED, True), (SignalState.GREEN, False)):
        graph, _ = four_way_intersection({})
        codes = {k: np.full(STEPS, SIGNAL_CODE[state if k == 0 else SignalState.RED], dtype=np.int8) for k in range(4)}
        # from the west on lane 1 (y = -1.75), 8 m/s, 22 m before its stop line at x = -10 at the prediction
        sdv = ((-32.0 - 8.0 * T0 * 0.1, -LANE_WIDTH / 2), 0.0, 8.0)
        scene = scene_from_scenario(
            constant_velocity_scenario(graph, [sdv], route=(1, 2, 100), signal_states=codes), T0
        )
        plan = plan_scene(scene, Obstacles.from_forecasts(scene, *NO_FORECAST))
        front = float((plan.xy[:, 0] + scene.sdv_size[0] / 2).max()) - 22.0  # relative to the stop line
        assert (front < 0.0) is stops, (state, front)
        assert plan.chosen_terms()["red_light"] == 0.0


def test_a_car_closing_in_from_behind_does_not_push_the_sdv_through_a_red() -> None:
    graph, _ = four_way_intersection({})
    codes = {k: np.full(STEPS, SIGNAL_CODE[SignalState.RED], dtype=np.int8) for k in range(4)}
    sdv = ((-32.0 - 8.0 * T0 * 0.1, -LANE_WIDTH / 2), 0.0, 8.0)
    follower = ((-42.0 - 14.0 * T0 * 0.1, -LANE_WIDTH / 2), 0.0, 14.0)  # 10 m behind, 6 m/s faster
    scenario = constant_velocity_scenario(graph, [sdv, follower], route=(1, 2, 100), signal_states=codes)
    scene = scene_from_scenario(scenario, T0)
    obstacles = Obstacles.from_forecasts(scene, *NO_FORECAST)
    assert obstacles.follower.tolist() == [True]
    plan = plan_scene(scene, obstacles)
    assert plan.chosen_terms()["red_light"] == 0.0
    assert float((plan.xy[:, 0] + scene.sdv_size[0] / 2).max()) < 22.0  # stops before the line


def test_open_loop_metrics_on_a_known_plan() -> None:
    """The logged SDV itself as the plan: L2 at 5 s is 0, progress its 50 m, no lateral acceleration or jerk;
    a car stopped on its path is a collision."""
    scene = road_scene([])
    heading = torch.zeros(11, dtype=torch.float64)
    m = plan_metrics(scene, scene.sdv_logged, heading)
    assert m["l2_5s"] == 0.0 and m["collision"] == 0.0
    assert math.isclose(m["progress_5s"], 50.0, abs_tol=1e-6)
    assert m["lateral_acceleration"] == 0.0 and m["jerk"] < 1e-9
    blocked = road_scene([(45.0, -LANE_WIDTH / 2)])
    assert plan_metrics(blocked, blocked.sdv_logged, heading)["collision"] == 1.0
    shifted = plan_metrics(scene, scene.sdv_logged + torch.tensor([3.0, 4.0], dtype=torch.float64), heading)
    assert math.isclose(shifted["l2_5s"], 5.0)


def _kinds(scene, xy: torch.Tensor, heading: torch.Tensor) -> list[tuple[int, int, CollisionKind]]:
    return [(a, t, CollisionKind(k)) for a, t, k in collision_events(scene, xy, heading).tolist()]


def test_collision_kinds_and_the_at_fault_metric() -> None:
    """Closed-form events on the two-lane road (SDV in lane 2, y = -1.75; waypoints every 0.5 s): the first
    overlapping step and its kind; the paper's metric counts every kind, the at-fault one FRONT and SIDE."""
    graph = two_lane_road("DASHED_WHITE", "DASHED_WHITE", length=200.0)
    still = torch.zeros(11, dtype=torch.float64)

    def scene_of(tracks):
        return scene_from_scenario(constant_velocity_scenario(graph, tracks, route=(2,)), T0)

    # REAR: the SDV stands at x = 50; a follower 20 m behind at 10 m/s: centres 5 m apart at t = 3 (1.5 s),
    # 0 m at t = 4 (the first overlap); the SDV is slower and in its lane
    rear = scene_of([((50.0, -LANE_WIDTH / 2), 0.0, 0.0), ((30.0 - 10.0 * T0 * 0.1, -LANE_WIDTH / 2), 0.0, 10.0)])
    assert _kinds(rear, rear.sdv_logged, still) == [(0, 4, CollisionKind.REAR)]
    m = plan_metrics(rear, rear.sdv_logged, still)
    assert m["collision"] == 1.0 and m["at_fault_collision"] == 0.0

    # FRONT: the SDV at 10 m/s from x = 10 drives into a car stopped at x = 45: first overlap when the gap
    # of the centres is below 4.5 m, 10 + 5 t > 40.5, t = 7
    front = road_scene([(45.0, -LANE_WIDTH / 2)])
    assert _kinds(front, front.sdv_logged, still) == [(0, 7, CollisionKind.FRONT)]
    m = plan_metrics(front, front.sdv_logged, still)
    assert m["collision"] == 1.0 and m["at_fault_collision"] == 1.0

    # SIDE: the SDV changes into lane 1 (quintic over 3 s) in front of a car there at 12 m/s, 6.5 m behind
    # at t = 0: at t = 3 the SDV's centre is on the divider (y = 0), the car 3.5 m behind and 1.75 m left:
    # an overlap, hit from behind by a faster car, but out of its lane: the SDV's fault
    change = scene_of(
        [((10.0 - 10.0 * T0 * 0.1, -LANE_WIDTH / 2), 0.0, 10.0), ((3.5 - 12.0 * T0 * 0.1, 1.75), 0.0, 12.0)]
    )
    t = torch.arange(11, dtype=torch.float64)
    u = (t / 6).clamp(max=1.0)
    xy = torch.stack([5.0 * t, LANE_WIDTH * u**3 * (10 - 15 * u + 6 * u**2)], -1)
    heading = headings_along(xy, torch.zeros((), dtype=torch.float64))
    assert _kinds(change, xy, heading) == [(0, 3, CollisionKind.SIDE)]
    assert plan_metrics(change, xy, heading)["at_fault_collision"] == 1.0
    # the same car, the SDV keeping its lane: no collision at all
    assert _kinds(change, change.sdv_logged, still) == []

    # ALREADY: a car overlapping the SDV's box in the log at t = 0, side by side at the same speed
    overlap = scene_of(
        [((10.0 - 10.0 * T0 * 0.1, -LANE_WIDTH / 2), 0.0, 10.0), ((11.0 - 10.0 * T0 * 0.1, -0.5), 0.0, 10.0)]
    )
    assert _kinds(overlap, overlap.sdv_logged, still) == [(0, 1, CollisionKind.ALREADY)]
    m = plan_metrics(overlap, overlap.sdv_logged, still)
    assert m["collision"] == 1.0 and m["at_fault_collision"] == 0.0
