"""What the planner and the open-loop metrics need of one scene (a scenario at a prediction time), in the
SDV frame at that time (origin at the SDV's centre, +x along its heading; every quantity below).

Built from the ``Scenario`` (``scene_from_scenario``) at the forecasts' waypoint times ``t_k = k dt``: the
SDV's state and logged future, the reference line of its route, the ground-truth boxes of every other actor
(``[A, T, 5]``, valid where logged), which of them exist at the prediction time (the only ones a planner
may know of), the drivable-area and red-light masks on ``PLANNING_GRID``. Forecasts are attached by
``Obstacles.from_forecasts``: the vehicles with forecast samples take them; every other actor present at
the prediction time (pedestrians, cyclists, vehicles without a forecast) takes its ground truth, repeated
over the samples, as in the paper.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import Tensor

from rl_prior.constants import NUM_WAYPOINTS, WAYPOINT_DT
from rl_prior.data.scenario import Scenario
from rl_prior.geometry import actor_to_world, world_to_actor, wrap_angle
from rl_prior.grid import RasterGrid
from rl_prior.maps.lane_graph import LaneGraph, LaneType
from rl_prior.maps.raster import _SOLID, centerline_distance_field, draw_polylines, fill_polygons, lane_mask
from rl_prior.maps.rules import red_lanes
from rl_prior.planning.kinematics import headings_along
from rl_prior.planning.reference import project, reference_line, route_lanes_chain

FOLLOWER_BEHIND_M = 2.25  # half a car: a centre behind the SDV's rear
FOLLOWER_LATERAL_M = 1.75  # half a lane
PLANNING_GRID = RasterGrid(x_min=-40.0, x_max=120.0, y_min=-60.0, y_max=60.0, resolution=0.5)
"""SDV-frame extent of the drivable and red-light masks: 5 s at 24 m/s ahead."""


@dataclass
class PlanningScene:
    """One scene in the SDV frame (module docstring). ``T`` waypoint times, ``A`` other actors.

    Attributes:
        scenario_id, time_index: provenance.
        dt: seconds between waypoints.
        sdv_pose: ``[3]`` the SDV frame in the world frame.
        sdv_speed: m/s at the prediction time.
        sdv_size: ``(length, width)``.
        sdv_logged: ``[T, 2]`` the SDV's logged positions (0 where not logged), ``sdv_logged_valid [T]``.
        reference: ``[N, 2]`` the reference line; ``s0, d0``: the SDV's Frenet coordinates on it; ``lateral0``:
            the lateral slope and curvature the proposals' moves start from with
            ``ProposalConfig.continue_lateral`` (0 but in closed loop: ``closed_loop.PlannerDriver``).
        actor_track: ``[A]`` scenario rows of the other actors (every one logged at some waypoint time).
        actor_boxes: ``[A, T, 5]`` ground-truth boxes, ``actor_valid [A, T]``.
        present: ``[A]`` logged at the prediction time.
        drivable, red: ``[X, Y]`` bool masks on ``grid`` (vehicle/bus lane surfaces; the lanes a red light
            forbids that the SDV could enter next, ``_red_ahead``).
        lane_distance: ``[X, Y]`` float32, metres to the nearest centerline of the lanes ahead (``_lanes_ahead``:
            the route chain's lanes, their neighbours in its direction, their successors).
        solid: ``[X, Y]`` bool, the solid lane markings (any with a solid line), 3 pixels wide.
        ahead: ``[X, Y]`` bool, the surface of the lanes ahead (``_lanes_ahead``).
    """

    scenario_id: str
    time_index: int
    dt: float
    sdv_pose: np.ndarray
    sdv_speed: float
    sdv_size: tuple[float, float]
    sdv_logged: Tensor
    sdv_logged_valid: Tensor
    reference: Tensor
    s0: float
    d0: float
    actor_track: Tensor
    actor_boxes: Tensor
    actor_valid: Tensor
    present: Tensor
    drivable: Tensor
    red: Tensor
    lane_distance: Tensor
    solid: Tensor
    ahead: Tensor
    lateral0: tuple[float, float] = (0.0, 0.0)
    grid: RasterGrid = PLANNING_GRID

    @property
    def num_steps(self) -> int:
        return self.sdv_logged.shape[0]

    @property
    def times(self) -> Tensor:
        return torch.arange(self.num_steps, dtype=torch.float64) * self.dt


def scene_from_scenario(
    scenario: Scenario, time_index: int, num_waypoints: int = NUM_WAYPOINTS, waypoint_dt: float = WAYPOINT_DT
) -> PlanningScene:
    """The ``PlanningScene`` of ``scenario`` at step ``time_index``; raises ``ValueError`` when the SDV is not
    logged then. The route is ``scenario.sdv_route`` when the source has a planner, else the lanes the SDV
    drives along (``rl_prior.planning.reference``)."""
    s = scenario
    sdv = s.sdv_index
    if not s.valid[sdv, time_index]:
        raise ValueError(f"planning scene {s.scenario_id}@{time_index}: the SDV is not logged at that step")
    stride = round(waypoint_dt / s.dt)
    if abs(stride * s.dt - waypoint_dt) > 1e-6:
        raise ValueError(f"planning scene {s.scenario_id}: waypoint_dt {waypoint_dt} is not a multiple of {s.dt}")
    steps = time_index + stride * np.arange(num_waypoints)
    inside = steps < s.num_steps
    st = np.clip(steps, 0, s.num_steps - 1)
    valid = s.valid[:, st] & inside  # [A_all, T]
    pose = np.array([*s.positions[sdv, time_index], s.headings[sdv, time_index]])
    xy = world_to_actor(s.positions[:, st], pose)  # [A_all, T, 2]
    heading = wrap_angle(s.headings[:, st] - pose[2])
    others = np.flatnonzero(valid.any(1) & (np.arange(s.num_tracks) != sdv))
    boxes = np.concatenate(
        [
            xy[others],
            heading[others, :, None],
            np.broadcast_to(s.box_sizes[others, None], (len(others), num_waypoints, 2)),
        ],
        -1,
    )
    boxes[~valid[others]] = 0.0
    route = s.sdv_route or ()
    line_world = reference_line(s.lane_graph, route, pose[:2], float(pose[2]))
    line = torch.from_numpy(world_to_actor(line_world, pose))
    s0, d0 = project(line, torch.zeros(2, dtype=torch.float64))
    graph, signals = s.lane_graph, s.signal_states_at(time_index)
    lanes = [seg for seg in graph.segments.values() if seg.lane_type in (LaneType.VEHICLE, LaneType.BUS)]
    ahead = _lanes_ahead(graph, route, pose)
    solid = np.zeros(PLANNING_GRID.shape, dtype=np.uint8)
    marks = [
        (m, line)
        for seg in lanes
        for m, line in ((seg.left_mark, seg.left_boundary), (seg.right_mark, seg.right_boundary))
    ]
    draw_polylines([line for m, line in marks if m in _SOLID], pose, PLANNING_GRID, solid, 1)
    solid = cv2.dilate(solid, np.ones((3, 3), np.uint8))  # a path stepping diagonally cannot slip through
    return PlanningScene(
        scenario_id=s.scenario_id,
        time_index=int(time_index),
        dt=waypoint_dt,
        sdv_pose=pose,
        sdv_speed=float(np.linalg.norm(s.velocities[sdv, time_index])),
        sdv_size=(float(s.box_sizes[sdv, 0]), float(s.box_sizes[sdv, 1])),
        sdv_logged=torch.from_numpy(np.where(valid[sdv, :, None], xy[sdv], 0.0)),
        sdv_logged_valid=torch.from_numpy(valid[sdv]),
        reference=line,
        s0=float(s0),
        d0=float(d0),
        actor_track=torch.from_numpy(others.astype(np.int64)),
        actor_boxes=torch.from_numpy(np.ascontiguousarray(boxes)),
        actor_valid=torch.from_numpy(valid[others]),
        present=torch.from_numpy(s.valid[others, time_index]),
        drivable=torch.from_numpy(fill_polygons([seg.polygon for seg in lanes], pose, PLANNING_GRID).astype(bool)),
        red=torch.from_numpy(lane_mask(graph, red_lanes(graph, signals) & ahead, pose, PLANNING_GRID).astype(bool)),
        lane_distance=torch.from_numpy(centerline_distance_field(graph, sorted(ahead), pose, PLANNING_GRID)),
        solid=torch.from_numpy(solid.astype(bool)),
        ahead=torch.from_numpy(lane_mask(graph, ahead, pose, PLANNING_GRID).astype(bool)),
    )


def _lanes_ahead(graph: LaneGraph, route: Sequence[int], pose: np.ndarray) -> set[int]:
    """The lanes the SDV may drive next: the route chain's lanes, their neighbours in its direction (left and
    right, repeatedly) and the successors of all of them. Oncoming lanes and the crossing connectors of other
    approaches are not among them: driving there is not lane keeping, and their red must not stop the SDV on
    its green."""
    chain = route_lanes_chain(graph, route, pose[:2], float(pose[2]))
    near, todo = set(chain), list(chain)
    while todo:
        seg = graph.segments[todo.pop()]
        for n in (seg.left_neighbor, seg.right_neighbor):
            if n is not None and n in graph.segments and n not in near:
                near.add(n)
                todo.append(n)
    return near | {succ for lane in near for succ in graph.segments[lane].successors if succ in graph.segments}


@dataclass
class Obstacles:
    """The actors the planner avoids: boxes ``[S, A', T, 5]`` in the SDV frame, ``valid [S, A', T]``, the
    scene's actor positions ``actor [A']`` they stand for, and ``forecast [A']`` (True: forecast samples,
    False: ground truth repeated over the S samples)."""

    boxes: Tensor
    valid: Tensor
    actor: Tensor
    forecast: Tensor

    @property
    def follower(self) -> Tensor:
        """``[A']`` actors directly behind the SDV at ``t = 0``: centre behind its rear (``x < -2.25 m``) and
        within half a lane of its axis (``|y| < 1.75 m``). They are not the planner's to avoid."""
        x, y = self.boxes[0, :, 0, 0], self.boxes[0, :, 0, 1]
        return (x < -FOLLOWER_BEHIND_M) & (y.abs() < FOLLOWER_LATERAL_M) & self.valid[0, :, 0]

    @classmethod
    def from_forecasts(cls, scene: PlanningScene, track: Tensor, samples: Tensor, world_pose: Tensor) -> Obstacles:
        """Obstacles of ``scene`` given forecast ``samples [S, B, T, 2]`` in each actor's frame, for scenario
        rows ``track [B]`` whose frames are ``world_pose [B, 3]`` (the samples' ``keys.WORLD_POSE``). The
        SDV's own forecast and forecasts of actors the scene does not list are ignored; a forecast sample's
        heading is that of its displacement (``headings_along``), its box the actor's logged size."""
        S = samples.shape[0]
        T = scene.num_steps
        if samples.shape[-2] != T:
            raise ValueError(f"planning: forecasts have {samples.shape[-2]} waypoints, the scene {T}")
        rows = {int(r): i for i, r in enumerate(scene.actor_track.tolist())}
        pick = [
            (b, rows[int(r)]) for b, r in enumerate(track.tolist()) if int(r) in rows and scene.present[rows[int(r)]]
        ]
        sdv_pose = torch.as_tensor(scene.sdv_pose, dtype=torch.float64)
        boxes = scene.actor_boxes[None].expand(S, -1, -1, -1).clone()
        valid = scene.actor_valid[None].expand(S, -1, -1).clone()
        forecast = torch.zeros(len(rows), dtype=torch.bool)
        if pick:
            b_idx = torch.tensor([b for b, _ in pick])
            a_idx = torch.tensor([a for _, a in pick])
            pose = world_pose[b_idx].to(torch.float64)  # [B', 3]
            world = actor_to_world(samples[:, b_idx].to(torch.float64), pose[None, :, None])  # [S, B', T, 2]
            local = world_to_actor(world, sdv_pose)
            heading0 = (pose[:, 2] - sdv_pose[2]).expand(S, -1)
            heading = headings_along(local, heading0)
            size = scene.actor_boxes[a_idx, :, 3:].amax(1)  # logged size (0 rows where invalid)
            boxes[:, a_idx] = torch.cat([local, heading[..., None], size[None, :, None].expand(S, -1, T, 2)], -1)
            valid[:, a_idx] = True
            forecast[a_idx] = True
        keep = scene.present.clone()
        return cls(boxes[:, keep], valid[:, keep], torch.nonzero(keep).squeeze(-1), forecast[keep])

    @classmethod
    def ground_truth(cls, scene: PlanningScene) -> Obstacles:
        """The oracle's obstacles: every actor of ``scene`` (also those that appear after the prediction time)
        with its logged boxes, valid where logged, as one sample. No planner can know this much; planning on
        it tests the planner and the metric, not a forecaster."""
        A = len(scene.actor_track)
        return cls(
            scene.actor_boxes[None].clone(),
            scene.actor_valid[None].clone(),
            torch.arange(A),
            torch.zeros(A, dtype=torch.bool),
        )
