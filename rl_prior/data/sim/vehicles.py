"""Rule-following (and rule-breaking) highway-env vehicles.

``RuleVehicle`` is highway-env's ``IDMVehicle`` (IDM car following, MOBIL lane changes, its steering and
bicycle dynamics) with what highway-env lacks added on top:

- traffic signals: a red stop line is a stationary obstacle for IDM; at a yellow the vehicle decides once
  (stop if it can comfortably, else go on, even if it turns red before the line); red-light runners
  ignore signals. Running a red = the front of the box crossing the stop line on red. No vehicle enters
  the intersection while a connector crossing its own is occupied (protected phases never cause that, a
  red-light runner in the box does; a runner also waits for a clear box before it runs);
- markings: lane changes only across dashed dividers (MOBIL, or mandatory towards the lanes of the planned
  turn); solid-line crossers also change lane once across a solid divider in each solid section they enter;
- lane successors and turns from the layout (``LaneInfo``), and a lane search limited to the lanes around
  the vehicle (highway-env scans every lane of the network at every step).

It records what the traffic-rule tests measure as events in its ``World``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from highway_env.road.road import LaneIndex
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from rl_prior.data.sim.layouts import SOLID_MARKS
from rl_prior.maps.lane_graph import SignalState

if TYPE_CHECKING:
    from rl_prior.data.sim.world import World

RED_APPROACH_M = 15.0  # a vehicle first in its lane arriving this close to a red stop line "faces" the red
RED_LASTING_S = 3.0  # ... if the red lasts at least this much longer (time to reach the line)
STOP_GAP_M = 2.0  # a vehicle stopping at a line leaves this gap between its front and the line
COMFORT_DECEL = 4.0  # m/s^2: a yellow is treated as red if stopping needs no more than this
LANE_CHANGE_END_MARGIN_M = 25.0  # no compliant lane change starts this close to the end of a dashed section
TURN_LOOKAHEAD_M = 30.0  # vehicles slow to the next lane's speed limit from this far before it


class RuleVehicle(IDMVehicle):
    """An IDM/MOBIL vehicle that obeys signals and markings unless it is one of the configured violators."""

    def __init__(
        self,
        world: World,
        vehicle_id: int,
        lane_index: LaneIndex,
        longitudinal: float,
        speed: float,
        target_speed: float,
        turn: str | None = None,
        red_light_runner: bool = False,
        solid_line_crosser: bool = False,
    ) -> None:
        self.world = world
        lane = world.layout.lane(lane_index)
        super().__init__(
            world.road,
            lane.position(longitudinal, 0.0),
            heading=lane.heading_at(longitudinal),
            speed=speed,
            target_lane_index=lane_index,
            target_speed=target_speed,
        )
        self.lane_index = lane_index
        self.lane = lane
        self.check_collisions = False
        self.vehicle_id = vehicle_id
        self.s_on: dict[LaneIndex, float] = {}  # longitudinal coordinates this step, set by World
        self.turn = turn
        self.red_light_runner = red_light_runner
        self.solid_line_crosser = solid_line_crosser
        self.leaving = False
        self._faced_red: set[LaneIndex] = set()
        self._near_red: set[LaneIndex] = set()
        self._solid_section: LaneIndex | None = None
        self._cross_at = np.inf
        self._to_front = np.inf  # distance from the box front to the stop line ahead, last step
        self._yellow_lane: LaneIndex | None = None
        self._yellow_go = False
        self.randomize_behavior()

    # --- route -------------------------------------------------------------------------------------------
    def next_lane(self, index: LaneIndex) -> LaneIndex | None:
        """The successor it takes at the end of lane ``index`` (its turn where the lane branches)."""
        successors = self.world.layout.lanes[index].successors
        if len(successors) <= 1:
            return successors[0] if successors else None
        lanes = self.world.layout.lanes
        for wanted in (self.turn, "straight"):
            for s in successors:
                if lanes[s].movement == wanted:
                    return s
        return successors[0]

    def desired_lane_ids(self) -> tuple[int, ...] | None:
        """Lane ids (on an approach road) that lead to this vehicle's turn; None if any lane will do."""
        if self.turn is None:
            return None
        return self.world.layout.turn_lanes.get(self.turn)

    def follow_road(self) -> None:
        if self.world.layout.lane(self.target_lane_index).after_end(self.position):
            nxt = self.next_lane(self.target_lane_index)
            if nxt is None:
                self.leaving = True
            else:
                self.target_lane_index = nxt

    # --- longitudinal --------------------------------------------------------------------------------------
    def idm(self, target_speed: float, gap: float | None, front_speed: float = 0.0) -> float:
        """IDM acceleration (highway-env's parameters) for a centre-to-centre ``gap`` to a front object."""
        v = max(self.speed, 0.0)
        acc = self.COMFORT_ACC_MAX * (1.0 - np.power(v / max(target_speed, 0.1), self.DELTA))
        if gap is not None:
            ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
            d_star = self.DISTANCE_WANTED + v * self.TIME_WANTED + v * (v - front_speed) / (2 * np.sqrt(ab))
            acc -= self.COMFORT_ACC_MAX * (d_star / max(gap, 0.1)) ** 2
        return acc

    def _stop_line_gap(self, s: float) -> float | None:
        """Gap to a stop line this vehicle must stop at (as an IDM obstacle), or None."""
        info = self.world.layout.lanes[self.lane_index]
        if not info.stop_line:
            return None
        nxt = self.next_lane(self.lane_index)
        signal = None if nxt is None else self.world.layout.lanes[nxt].signal
        if signal is None:
            return None
        state = self.world.signal_states[signal]
        to_front = self.lane.length - s - self.LENGTH / 2
        facing = state is SignalState.RED and 0.0 < to_front < RED_APPROACH_M <= self._to_front
        if facing and self.lane_index not in self._faced_red:
            # a red faced: arriving within RED_APPROACH_M of the line during the red (not stopped there on the
            # yellow: runners never are), first in the lane, with the red lasting long enough to reach it
            lasting = self.world.signals.red_remaining(signal, self.world.t) >= RED_LASTING_S
            if lasting and self.world.leader_on_lane(self, self.lane_index, s) is None:
                self._faced_red.add(self.lane_index)
                episode = (self.lane_index, self.world.signals.red_episode(signal, self.world.t))
                self.world.event("red_faced", self, runner=self.red_light_runner, episode=episode)
        near = state is SignalState.RED and 0.0 < to_front < RED_APPROACH_M and self.lane_index not in self._near_red
        if near and self.world.leader_on_lane(self, self.lane_index, s) is None:
            self._near_red.add(self.lane_index)  # at the head of the lane before a red line, for any reason
            self.world.event("red_near", self, runner=self.red_light_runner)
        # crossing the stop line (the front of the box) on red is what running a red light means
        if state is SignalState.RED and self._to_front >= 0.0 > to_front:
            self.world.event("red_entry", self, runner=self.red_light_runner)
        self._to_front = to_front
        stop_gap = to_front - STOP_GAP_M + self.DISTANCE_WANTED
        # nobody enters the box while a crossing path is taken (only violators ever make that happen)
        if to_front > 0.0 and self._crossing_taken(nxt):
            return stop_gap
        if self.red_light_runner:
            return None
        if state is SignalState.YELLOW and self._yellow_lane != self.lane_index:
            # decided once, at the first yellow seen: stop if it comfortably can, else go (and keep going)
            self._yellow_lane = self.lane_index
            self._yellow_go = self.speed**2 > 2 * COMFORT_DECEL * max(to_front - STOP_GAP_M, 0.0)
        committed = self._yellow_lane == self.lane_index and self._yellow_go
        if state is SignalState.GREEN or committed or to_front < -0.5:
            return None
        return stop_gap

    def _crossing_taken(self, connector: LaneIndex) -> bool:
        occupancy = self.world.occupancy
        return any(occupancy.get(c) for c in self.world.layout.lanes[connector].conflicts)

    def _target_speed(self, s: float) -> float:
        speed = min(self.target_speed, self.lane.speed_limit or np.inf)
        nxt = self.next_lane(self.lane_index)
        if nxt is not None and self.lane.length - s < TURN_LOOKAHEAD_M:
            speed = min(speed, self.world.layout.lane(nxt).speed_limit or np.inf)
        return speed

    def act(self, action: dict | str | None = None) -> None:
        self.follow_road()
        self.change_lane_policy()
        steering = float(
            np.clip(
                self.steering_control(self.target_lane_index),
                -self.MAX_STEERING_ANGLE,
                self.MAX_STEERING_ANGLE,
            )
        )
        s = self._s()
        target = self._target_speed(s)
        lanes = (
            [self.lane_index]
            if self.target_lane_index == self.lane_index
            else [self.lane_index, self.target_lane_index]
        )
        acc = np.inf
        for lane in lanes:
            gap, front_speed = self.world.leader_gap(self, lane)
            acc = min(acc, self.idm(target, gap, front_speed))
        stop_gap = self._stop_line_gap(s)
        if stop_gap is not None:
            acc = min(acc, self.idm(target, stop_gap, 0.0))
        # IDM may brake harder than the speed left in one step: stop instead of reversing
        acc = max(float(np.clip(acc, -self.ACC_MAX, self.ACC_MAX)), -max(self.speed, 0.0) / self.world.dt)
        Vehicle.act(self, {"steering": steering, "acceleration": acc})

    # --- lateral -------------------------------------------------------------------------------------------
    def _may_cross(self, side: LaneIndex, s: float) -> bool:
        """Compliant rule: the divider into ``side`` is not solid and the dashed stretch does not end soon."""
        layout = self.world.layout
        if layout.divider(self.lane_index, side) in SOLID_MARKS:
            return False
        if self.lane.length - s < LANE_CHANGE_END_MARGIN_M:
            nxt, nxt_side = self.next_lane(self.lane_index), self.next_lane(side)
            if nxt is None or nxt_side is None or layout.divider(nxt, nxt_side) in SOLID_MARKS | {None}:
                return False
        return True

    def _gap_clear(self, side: LaneIndex, margin: float = 10.0) -> bool:
        lane = self.world.layout.lane(side)
        s = lane.local_coordinates(self.position)[0]
        return all(abs(o - s) > margin for o, v in self.world.occupancy.get(side, ()) if v is not self)

    def change_lane_policy(self) -> None:
        if self.lane_index != self.target_lane_index:
            return  # a lane change (or the switch to the next lane) is under way
        info = self.world.layout.lanes[self.lane_index]
        s = self._s()
        sides = [n for n in (info.left, info.right) if n is not None]
        if self.solid_line_crosser and self._solid_section == self.lane_index and s > self._cross_at:
            for side in sides:
                if self.world.layout.divider(self.lane_index, side) in SOLID_MARKS and self._gap_clear(side):
                    self.target_lane_index = side
                    self._cross_at = np.inf
                    return
        if abs(self.speed) < 1.0:
            return
        if self.timer < self.LANE_CHANGE_DELAY:
            return
        self.timer = 0.0
        desired = self.desired_lane_ids()
        if desired is not None and info.approach:
            if self.lane_index[2] in desired:
                return
            toward = info.left if self.lane_index[2] > max(desired) else info.right
            if toward is not None and self._may_cross(toward, s):
                new_front, new_rear = self.road.neighbour_vehicles(self, toward)
                if new_rear is None or self.acceleration(new_rear, self) > -3.0:
                    self.target_lane_index = toward
            return
        for side in sides:
            if self._may_cross(side, s) and self.mobil(side):
                self.target_lane_index = side
                return

    # --- state ---------------------------------------------------------------------------------------------
    def _s(self) -> float:
        """Longitudinal coordinate on the current lane (from the world's lane index of this step if there)."""
        s = self.s_on.get(self.lane_index)
        return self.lane.local_coordinates(self.position)[0] if s is None else s

    def on_state_update(self) -> None:
        layout = self.world.layout
        old = self.lane_index
        if self.target_lane_index == old:
            s, lat = self.lane.local_coordinates(self.position)
            if abs(lat) < self.lane.width_at(s) / 4 and 0.0 <= s < self.lane.length - 1.0:
                return  # well inside its lane, not at its end: no other lane can be closer
        candidates = {old, self.target_lane_index}
        for index in (old, self.target_lane_index):
            info = layout.lanes[index]
            candidates.update(n for n in (info.left, info.right) if n is not None)
            candidates.update(info.successors)
        new = min(
            sorted(candidates),
            key=lambda i: layout.lane(i).distance_with_heading(self.position, self.heading),
        )
        if new == old:
            return
        self.lane_index, self.lane = new, layout.lane(new)
        info = layout.lanes[new]
        if info.signal is not None:
            self.world.event("movement", self, movement=info.movement)
        mark = layout.divider(old, new)
        nxt_old = self.next_lane(old)
        if mark is None and nxt_old is not None:  # a lane change finished on the next section's lanes
            mark = layout.divider(nxt_old, new)
        if mark in SOLID_MARKS:
            exposed = self._solid_section is not None and self._solid_section in (old, nxt_old)
            self.world.event("solid_crossing", self, crosser=self.solid_line_crosser, exposed=exposed)
            self._solid_section = None
        elif mark is None and any(
            layout.divider(new, n) in SOLID_MARKS for n in (info.left, info.right) if n is not None
        ):
            # entered a section where a divider next to this lane is solid
            self._solid_section = new
            self._cross_at = self.world.rng.uniform(0.0, 0.25) * self.lane.length
            self.world.event("solid_section", self, crosser=self.solid_line_crosser)
