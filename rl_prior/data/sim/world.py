"""The simulation loop: a layout, its signal controller and ``RuleVehicle``s on a highway-env ``Road``."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np
from highway_env.road.road import LaneIndex, Road

from rl_prior.data.sim.layouts import Layout
from rl_prior.data.sim.signals import SignalController
from rl_prior.data.sim.vehicles import RuleVehicle

LEADER_LOOKAHEAD_LANES = 2


@dataclass
class TrafficConfig:
    """How traffic is generated on a layout."""

    spawn_rate: float = 0.12  # new vehicles per second per entry lane (Poisson)
    initial_gap_m: float = 30.0  # mean extra spacing of the initial vehicles beyond the minimum
    min_gap_m: float = 12.0
    red_light_runner_fraction: float = 0.05
    solid_line_crosser_fraction: float = 0.05
    turn_probabilities: tuple[float, float, float] = (0.25, 0.5, 0.25)  # left, straight, right
    speed_factor: tuple[float, float] = (0.75, 1.0)  # desired speed as a fraction of the speed limit


class World:
    """Steps vehicles at ``dt`` (highway-env dynamics); ``event()`` records rule events once ``counting``."""

    def __init__(self, layout: Layout, traffic: TrafficConfig, seed: int, dt: float = 0.1) -> None:
        self.layout = layout
        self.dt = dt
        self.traffic = traffic
        self.rng = np.random.default_rng(seed)
        # connected lanes: MOBIL's safety check must see a follower still on the previous road section
        self.road = Road(
            network=layout.network,
            np_random=np.random.RandomState(seed % 2**32),
            neighbour_vehicles_connected_lanes=True,
        )
        controller = SignalController(layout.phases, list(layout.signals))
        controller.offset_s = float(self.rng.uniform(0.0, controller.cycle_s)) if layout.phases else 0.0
        self.signals = controller
        self.t = 0.0
        self.signal_states = controller.states(0.0)
        self.occupancy: dict[LaneIndex, list[tuple[float, RuleVehicle]]] = {}
        self.events: list[tuple[str, int, dict]] = []
        self.counting = False
        self._next_id = 0
        self._populate()

    @property
    def vehicles(self) -> list[RuleVehicle]:
        return self.road.vehicles

    def event(self, kind: str, vehicle: RuleVehicle, **info) -> None:
        if self.counting:
            self.events.append((kind, vehicle.vehicle_id, {"t": self.t, **info}))

    # --- vehicles ------------------------------------------------------------------------------------------
    def _turn_for(self, lane: LaneIndex) -> str | None:
        info = self.layout.lanes[lane]
        if not info.approach:
            return None
        p = np.asarray(self.traffic.turn_probabilities, dtype=np.float64)
        turns = ["left", "straight", "right"]
        if info.stop_line:  # already in the solid section: the turn must be one this lane serves
            allowed = np.array([lane[2] in self.layout.turn_lanes[t] for t in turns])
            p = p * allowed
        return turns[int(self.rng.choice(3, p=p / p.sum()))]

    def spawn(self, lane: LaneIndex, s: float, speed_fraction: float | None = None) -> RuleVehicle:
        limit = self.layout.lane(lane).speed_limit
        factor = self.rng.uniform(*self.traffic.speed_factor)
        v = RuleVehicle(
            self,
            self._next_id,
            lane,
            s,
            speed=limit * factor * (speed_fraction if speed_fraction is not None else 1.0),
            target_speed=limit * factor,
            turn=self._turn_for(lane),
            red_light_runner=bool(self.rng.random() < self.traffic.red_light_runner_fraction),
            solid_line_crosser=bool(self.rng.random() < self.traffic.solid_line_crosser_fraction),
        )
        self._next_id += 1
        self.road.vehicles.append(v)
        return v

    def _populate(self) -> None:
        """Initial vehicles spread along every non-intersection lane (the warm-up then settles them)."""
        for lane, info in sorted(self.layout.lanes.items()):
            if info.is_intersection:
                continue
            length = self.layout.lane(lane).length
            s = self.rng.exponential(self.traffic.initial_gap_m)
            while s < length - 5.0:
                self.spawn(lane, s, speed_fraction=0.8)
                s += self.traffic.min_gap_m + self.rng.exponential(self.traffic.initial_gap_m)

    def _spawn_new(self, dt: float) -> None:
        p = 1.0 - np.exp(-self.traffic.spawn_rate * dt)
        for lane in self.layout.entries:
            if self.rng.random() >= p:
                continue
            ahead = self.occupancy.get(lane, [])
            if ahead and ahead[0][0] < self.traffic.min_gap_m + 5.0:
                continue
            self.spawn(lane, 0.0, speed_fraction=0.9)

    # --- neighbours ----------------------------------------------------------------------------------------
    def _index_lanes(self) -> None:
        """Per lane, the vehicles on it (or changing into it) sorted by their longitudinal coordinate."""
        occ: dict[LaneIndex, list[tuple[float, RuleVehicle]]] = defaultdict(list)
        for v in self.vehicles:
            lanes = [v.lane_index] if v.target_lane_index == v.lane_index else [v.lane_index, v.target_lane_index]
            v.s_on = {lane: self.layout.lane(lane).local_coordinates(v.position)[0] for lane in lanes}
            for lane in lanes:
                occ[lane].append((v.s_on[lane], v))
        for entries in occ.values():
            entries.sort(key=lambda e: e[0])
        self.occupancy = occ

    def leader_on_lane(self, vehicle: RuleVehicle, lane: LaneIndex, s: float) -> tuple[float, RuleVehicle] | None:
        for s_other, other in self.occupancy.get(lane, ()):
            if other is not vehicle and s_other > s:
                return s_other, other
        return None

    def leader_gap(self, vehicle: RuleVehicle, lane: LaneIndex) -> tuple[float | None, float]:
        """Centre-to-centre distance along ``vehicle``'s path on ``lane`` (and the lanes it takes next) to the
        nearest vehicle ahead, and that vehicle's speed; ``(None, 0)`` if there is none."""
        s = vehicle.s_on.get(lane)
        if s is None:
            s = self.layout.lane(lane).local_coordinates(vehicle.position)[0]
        offset = 0.0
        for _ in range(LEADER_LOOKAHEAD_LANES + 1):
            found = self.leader_on_lane(vehicle, lane, s)
            if found is not None:
                return offset + found[0] - s, found[1].speed
            offset += self.layout.lane(lane).length - s
            nxt = vehicle.next_lane(lane)
            if nxt is None:
                break
            lane, s = nxt, -1e-9
        return None, 0.0

    # --- loop ----------------------------------------------------------------------------------------------
    def step(self) -> None:
        dt = self.dt
        self.signal_states = self.signals.states(self.t)
        self._index_lanes()
        for v in self.vehicles:
            v.act()
        for v in self.vehicles:
            v.step(dt)
        self.road.vehicles = [v for v in self.vehicles if not v.leaving]
        self._index_lanes()
        self._spawn_new(dt)
        self.t += dt
