"""The closed-loop planner's collision check between the plan's waypoints (``closed_loop_checks.recheck_collisions``):
a car crossing the SDV's path between two 0.5 s waypoints is missed by the open-loop planner's check and
caught every 0.1 s, on true boxes and on forecast waypoints interpolated."""

from __future__ import annotations

import numpy as np
import torch
from hand_maps import LANE_WIDTH, two_lane_road

from rl_prior.planning import Obstacles, plan_scene, scene_from_scenario
from rl_prior.planning.closed_loop_checks import (
    HEADWAY_RAMP_S,
    fine_obstacles,
    headway_boxes,
    recheck_collisions,
    true_fine_obstacles,
)
from rl_prior.planning.costs import COST_TERMS
from rl_prior.planning.planner import PlannerConfig
from rl_prior.planning.proposals import ProposalConfig, make_proposals

from .scenes import constant_velocity_scenario

T0 = 20
CROSS_SPEED = 16.0  # m/s: 4 m per quarter second, past the 3.25 m the boxes need to overlap across
SDV = ((10.0 - 10.0 * T0 * 0.1, -LANE_WIDTH / 2), 0.0, 10.0)  # lane 2 at 10 m/s, at x = 10 at T0


def crossing_scene(at: tuple[float, float] | None, t_cross: float):  # noqa: ANN201
    """The two-lane road, the SDV in lane 2 and, with ``at`` (world), a car crossing it along +y whose
    centre is at ``at`` ``t_cross`` s after the prediction time."""
    tracks = [SDV]
    if at is not None:
        t = T0 * 0.1 + t_cross
        tracks.append(((at[0], at[1] - CROSS_SPEED * t), np.pi / 2, CROSS_SPEED))
    sc = constant_velocity_scenario(two_lane_road("DASHED_WHITE", "DASHED_WHITE", length=200.0), tracks, route=(2,))
    return sc, scene_from_scenario(sc, T0)


def planned_beside(marking: str, length: float, other: tuple, config: PlannerConfig):  # noqa: ANN201
    """The two-lane road (``marking`` lines, ``length`` m), the SDV in lane 2 and ``other`` (a
    constant-velocity track): the planning scene, the plan on its true waypoints and the true boxes every
    0.1 s."""
    sc = constant_velocity_scenario(two_lane_road(marking, marking, length=length), [SDV, other], route=(2,))
    scene = scene_from_scenario(sc, T0)
    return scene, plan_scene(scene, Obstacles.ground_truth(scene), config), true_fine_obstacles(sc, scene, T0, 5)


def test_a_car_crossing_between_two_waypoints_is_caught_every_tenth_of_a_second() -> None:
    config = PlannerConfig()
    _, free = crossing_scene(None, 0.0)
    chosen = plan_scene(free, Obstacles.ground_truth(free), config).chosen
    times = torch.tensor([0.0, 1.25], dtype=torch.float64)
    p = make_proposals(free.reference, free.s0, free.d0, free.sdv_speed, 0.0, times, config.proposals)
    where = p.xy[chosen, 1].numpy() + free.sdv_pose[:2]  # the chosen plan at 1.25 s, world (heading along +x)
    sc, scene = crossing_scene((float(where[0]), float(where[1])), 1.25)  # 4 m off it at 1.0 and 1.5 s
    coarse = plan_scene(scene, Obstacles.ground_truth(scene), config)
    col = COST_TERMS.index("collision")
    assert coarse.chosen == chosen and coarse.terms[chosen, col] == 0.0  # missed at every waypoint
    for fine in (true_fine_obstacles(sc, scene, T0, 5), fine_obstacles(Obstacles.ground_truth(scene), 5)):
        assert fine.boxes.shape[2] == 51
        checked = recheck_collisions(coarse, scene, fine, 0.1, config)
        assert checked.terms[chosen, col] == 1.0  # caught
        assert checked.chosen != chosen and checked.terms[checked.chosen, col] == 0.0
        others = [i for i in range(len(COST_TERMS)) if i != col]
        assert torch.equal(checked.terms[:, others], coarse.terms[:, others])  # the other terms are the planner's
    # the interpolated forecast of a car driven straight at constant speed is its true path
    true, interpolated = true_fine_obstacles(sc, scene, T0, 5), fine_obstacles(Obstacles.ground_truth(scene), 5)
    assert torch.allclose(true.boxes.double(), interpolated.boxes.double(), atol=1e-6)
    assert torch.equal(true.valid, interpolated.valid)


def test_the_margin_keeps_the_sdv_off_a_car_it_would_pass_close() -> None:
    """A car parked 0.2 m beside the SDV's lane-keeping path is no collision with exact boxes and one with
    the 0.3 m margin."""
    config = PlannerConfig()
    _, free = crossing_scene(None, 0.0)
    chosen = plan_scene(free, Obstacles.ground_truth(free), config).chosen
    assert float(free.d0) == 0.0 and float(free.reference[:, 1].abs().max()) < 1e-9  # along the lane's axis
    assert float(plan_scene(free, Obstacles.ground_truth(free), config).proposals.d[chosen].abs().max()) < 1e-9
    parked = ((40.0, -LANE_WIDTH / 2 + 2.0 + 0.2), 0.0, 0.0)  # both 2 m wide: 0.2 m between the boxes
    scene, coarse, fine = planned_beside("DASHED_WHITE", 200.0, parked, config)
    col = COST_TERMS.index("collision")
    assert recheck_collisions(coarse, scene, fine, 0.1, config).terms[chosen, col] == 0.0
    assert recheck_collisions(coarse, scene, fine, 0.1, config, margin_m=0.3).terms[chosen, col] == 1.0


def test_the_privileged_floor_no_longer_turns_across_an_oncoming_car() -> None:
    """Scenario 218 of the uncalibrated data (the default then), non-reactive (the closing note of issue 22's
    first round: its one at-fault collision of the privileged floor): on the planner's 0.5 s checks the SDV turns
    left across an oncoming car the true future shows (free at every waypoint, overlapping it from 1.6 to 1.9 s);
    checked every 0.1 s with the margin it waits."""
    from rl_prior.data.sumo import SumoConfig, load_scenario
    from rl_prior.data.sumo.live import scenario_start
    from rl_prior.planning.closed_loop import PRIVILEGED, EpisodeConfig, PlannerDriver, run_episode
    from rl_prior.planning.closed_loop_metrics import episode_metrics

    cfg, n, config = SumoConfig.uncalibrated(), 218, EpisodeConfig(reactive=False, duration_s=3.0)
    sc, start = load_scenario(n, cfg), scenario_start(n, cfg)
    old = run_episode(sc, start, cfg, PlannerDriver(PRIVILEGED, fine_collisions=False, collision_margin_m=0.0), config)
    m = episode_metrics(old)
    assert m["at_fault_collision"] == 1.0
    assert (m["collision_with"], m["collision_kind"], m["collision_t_s"]) == ("v109", "FRONT", 1.6)
    assert m["at_fault_vehicle_collision"] == 1.0  # a car
    assert episode_metrics(run_episode(sc, start, cfg, PlannerDriver(PRIVILEGED), config))["at_fault_collision"] == 0.0


def test_a_pedestrian_grazed_at_a_corner_is_at_fault_but_not_a_vehicle_collision() -> None:
    """Scenario 247 of the default data, SUMO's own driver: on its right turn's junction lane it passes a
    pedestrian standing on the corner 1.2 m from its centre (its half width 0.9 m, the walker's 0.3 m): the
    box checker's at-fault collision, not one with a vehicle (``closed_loop_metrics`` docstring)."""
    from rl_prior.data.sumo import SumoConfig, load_scenario
    from rl_prior.data.sumo.live import scenario_start
    from rl_prior.planning.closed_loop import EXPERT, run_episode
    from rl_prior.planning.closed_loop_metrics import episode_metrics

    cfg, n = SumoConfig(), 247
    m = episode_metrics(run_episode(load_scenario(n, cfg), scenario_start(n, cfg), cfg, EXPERT))
    assert (m["at_fault_collision"], m["at_fault_vehicle_collision"], m["sumo_collision"]) == (1.0, 0.0, 0.0)
    assert m["collision_with"].startswith("p") and m["collision_kind"] == "SIDE"


def test_a_car_inside_the_margin_now_is_checked_with_the_exact_box() -> None:
    """A car parked 0.2 m beside the SDV at the prediction time, in the next lane: with the margin every
    proposal would collide with it at once (and the planner would pick the boldest); its exact box is used."""
    config = PlannerConfig()
    beside = ((10.0, -LANE_WIDTH / 2 + 2.0 + 0.2), 0.0, 0.0)
    sc = constant_velocity_scenario(
        two_lane_road("DASHED_WHITE", "DASHED_WHITE", length=200.0), [SDV, beside], route=(2,)
    )
    scene = scene_from_scenario(sc, T0)
    coarse = plan_scene(scene, Obstacles.ground_truth(scene), config)
    checked = recheck_collisions(coarse, scene, true_fine_obstacles(sc, scene, T0, 5), 0.1, config, margin_m=0.3)
    col = COST_TERMS.index("collision")
    assert checked.terms[checked.chosen, col] == 0.0 and int((checked.terms[:, col] == 0).sum()) > 100
    assert checked.chosen == coarse.chosen  # driving on in its lane, as with exact boxes


def test_the_headway_grows_the_box_ahead_by_the_time_gap_at_its_speed() -> None:
    """Closed form on the straight lane: a proposal holding the SDV's 10 m/s has its box grown ahead by
    ``h min(t / ramp, 1) v`` (none now, half at half the ramp, all of it after), its rear where it was."""
    config = PlannerConfig()
    _, scene = crossing_scene(None, 0.0)
    times = torch.tensor([0.0, HEADWAY_RAMP_S / 2, HEADWAY_RAMP_S, 4.0], dtype=torch.float64)
    p = make_proposals(scene.reference, scene.s0, scene.d0, 10.0, 0.0, times, config.proposals)
    hold = int(((p.target_speed - 10.0).abs() + p.target_offset.abs()).argmin())
    assert abs(float(p.target_speed[hold]) - 10.0) < 0.4 and float(p.target_offset[hold]) == 0.0
    speed = torch.gradient(p.s[hold], spacing=(times,))[0]
    exact, grown = p.boxes(4.5, 2.0)[hold], headway_boxes(p, times, 4.5, 2.0, headway_s=1.5)[hold]
    ahead = 1.5 * torch.tensor([0.0, 0.5, 1.0, 1.0], dtype=torch.float64) * speed
    assert torch.allclose(grown[:, 3] - exact[:, 3], ahead)
    assert torch.allclose(grown[:, 0] - exact[:, 0], ahead / 2)  # along +x: the rear held
    assert torch.equal(grown[:, [1, 2, 4]], exact[:, [1, 2, 4]])
    assert torch.equal(headway_boxes(p, times, 4.5, 2.0, headway_s=0.0), p.boxes(4.5, 2.0))


def test_the_headway_keeps_a_time_gap_behind_a_car_at_the_same_speed() -> None:
    """A car 10 m ahead (5.5 m between the boxes) at the SDV's 10 m/s: following it at that speed is free with
    exact boxes; a 1 s gap at 10 m/s is 10 m, so with the headway the plan drops back and is free of it."""
    config = PlannerConfig()
    leader = ((10.0 - 10.0 * T0 * 0.1 + 10.0, -LANE_WIDTH / 2), 0.0, 10.0)
    scene, coarse, fine = planned_beside("SOLID_WHITE", 300.0, leader, config)
    col = COST_TERMS.index("collision")
    exact = recheck_collisions(coarse, scene, fine, 0.1, config)
    gap = recheck_collisions(coarse, scene, fine, 0.1, config, headway_s=1.0)
    assert exact.terms[exact.chosen, col] == 0.0 and gap.terms[gap.chosen, col] == 0.0
    assert gap.terms[exact.chosen, col] == 1.0  # the exact plan within a second of the car
    s = lambda plan: float(plan.proposals.s[plan.chosen, -1])  # noqa: E731
    assert s(gap) < s(exact)


def test_the_privileged_floor_keeps_a_gap_to_a_car_braking_past_its_horizon() -> None:
    """Scenario 221 of the default data, reactive (``closed_loop`` docstring), with the proposals it was found
    on (each lateral move from rest; with the move going on, ``CLOSED_LOOP_PROPOSALS``, 221 is free without
    the gap too): without the time gap the privileged floor follows the car ahead so closely that it cannot
    stop when the car brakes after 7 s (its front meets it); with the default gap it stays behind."""
    from rl_prior.data.sumo import SumoConfig, load_scenario
    from rl_prior.data.sumo.live import scenario_start
    from rl_prior.planning.closed_loop import PRIVILEGED, PlannerDriver, run_episode
    from rl_prior.planning.closed_loop_checks import HEADWAY_S
    from rl_prior.planning.closed_loop_metrics import episode_metrics

    cfg, n, from_rest = SumoConfig(), 221, PlannerConfig(ProposalConfig(continue_lateral=False))
    sc, start = load_scenario(n, cfg), scenario_start(n, cfg)
    close = episode_metrics(run_episode(sc, start, cfg, PlannerDriver(PRIVILEGED, from_rest, headway_s=0.0)))
    assert (close["at_fault_collision"], close["collision_kind"]) == (1.0, "FRONT") and close["collision_t_s"] > 7.0
    assert HEADWAY_S == 1.0
    kept = episode_metrics(run_episode(sc, start, cfg, PlannerDriver(PRIVILEGED, from_rest)))
    assert kept["collision"] == 0.0 and kept["progress"] > 0.9 * close["progress"]


def test_the_privileged_floor_finishes_its_lane_change_before_the_queue() -> None:
    """Scenario 679 of the default data, reactive (``rl_prior.planning.proposals`` docstring): the SDV starts
    a lane (3.2 m) right of its route lane, behind a queue in its own. Each lateral move from rest, it
    covers half of that in 8 s and meets the queue (its front, at fault); going on from its slope and
    curvature (the closed-loop default) it is in the route lane within 3 s and drives on free."""
    from rl_prior.data.sumo import SumoConfig, load_scenario
    from rl_prior.data.sumo.live import scenario_start
    from rl_prior.planning.closed_loop import CLOSED_LOOP_PROPOSALS, PRIVILEGED, PlannerDriver, run_episode
    from rl_prior.planning.closed_loop_metrics import episode_metrics

    cfg, n = SumoConfig(), 679
    sc, start = load_scenario(n, cfg), scenario_start(n, cfg)
    from_rest = PlannerConfig(ProposalConfig(continue_lateral=False))
    met = episode_metrics(run_episode(sc, start, cfg, PlannerDriver(PRIVILEGED, from_rest)))
    assert (met["at_fault_collision"], met["collision_kind"]) == (1.0, "FRONT")
    assert CLOSED_LOOP_PROPOSALS.continue_lateral
    free = episode_metrics(run_episode(sc, start, cfg, PlannerDriver(PRIVILEGED)))
    assert free["collision"] == 0.0 and free["progress"] > met["progress"]
