"""Simulated scenarios from a seed: build a layout, warm traffic up, record, export as a ``Scenario``.

Deterministic from ``(seed, SimConfig)``: every random draw comes from generators seeded by ``seed``.
Headless: nothing is rendered. ``generate_scenarios`` runs seeds in parallel worker processes.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context

import numpy as np

from rl_prior.data.scenario import ActorType, Scenario, signal_codes
from rl_prior.data.sim.layouts import Layout, four_way_intersection, multi_lane_road
from rl_prior.data.sim.world import TrafficConfig, World

LAYOUTS = ("four_way_intersection", "multi_lane_road")


@dataclass
class SimConfig:
    """What the simulator source generates; part of the sample-cache key."""

    layouts: tuple[str, ...] = LAYOUTS  # seed i uses layouts[i % len(layouts)]
    dt: float = 0.1  # s, simulation and recording step (the AV2 rate)
    warmup_s: float = 8.0  # simulated before recording, so the initial placement settles
    duration_s: float = 11.0  # recorded (110 steps: the AV2 forecasting scenario length)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    intersection_spawn_rate: float = 0.12  # per entry lane per second
    road_spawn_rate: float = 0.25

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class SimStats:
    """Counts of the rule events recorded after the warm-up (what the traffic-rule tests measure).

    A red is "faced" by the first vehicle to arrive within 15 m of a red stop line, first in its lane, during
    one red stretch lasting at least 3 s more (later arrivals are left out: whether they are first depends on
    whether the one before ran the red; vehicles that stopped on the yellow did not arrive during the red), at
    least ``RESOLVE_S`` before the recording ends (time to reach the line). A solid section is "entered" by
    every vehicle driving into a lane with a solid divider beside it.
    """

    red_near: int = 0  # vehicles at the head of their lane within 15 m of a red line (for compliance checks)
    red_faced: int = 0
    red_faced_by_runners: int = 0
    red_entries_by_runners: int = 0  # runners crossing the stop line on the red they faced
    red_entries_by_compliant: int = 0  # any crossing of a stop line on red by a compliant vehicle
    solid_sections: int = 0
    solid_sections_by_crossers: int = 0
    solid_crossings_by_crossers: int = 0  # crossers crossing a solid line out of a section they entered
    solid_crossings_by_compliant: int = 0  # any solid-line crossing by a compliant vehicle
    movements: Counter = field(default_factory=Counter)

    RESOLVE_S = 3.0

    @classmethod
    def from_events(cls, events: list[tuple[str, int, dict]], end_t: float) -> SimStats:
        st = cls()
        episodes: set = set()
        faced_runner: set[int] = set()
        crosser_in_section: set[int] = set()
        for kind, vid, info in events:
            if kind == "red_near":
                st.red_near += 1
            elif kind == "red_faced":
                if info["episode"] in episodes or info["t"] > end_t - cls.RESOLVE_S:
                    continue
                episodes.add(info["episode"])
                st.red_faced += 1
                if info["runner"]:
                    st.red_faced_by_runners += 1
                    faced_runner.add(vid)
            elif kind == "red_entry":
                if not info["runner"]:
                    st.red_entries_by_compliant += 1
                elif vid in faced_runner:
                    st.red_entries_by_runners += 1
                    faced_runner.discard(vid)
            elif kind == "solid_section":
                st.solid_sections += 1
                st.solid_sections_by_crossers += info["crosser"]
                if info["crosser"]:
                    crosser_in_section.add(vid)
            elif kind == "solid_crossing":
                if not info["crosser"]:
                    st.solid_crossings_by_compliant += 1
                elif info["exposed"] and vid in crosser_in_section:
                    # only crossings out of a section whose entry was counted (not one entered in the warm-up)
                    st.solid_crossings_by_crossers += 1
                    crosser_in_section.discard(vid)
            elif kind == "movement":
                st.movements[info["movement"]] += 1
        return st

    def merge(self, other: SimStats) -> SimStats:
        out = SimStats(movements=self.movements + other.movements)
        for name in self.__dataclass_fields__:
            if name != "movements":
                setattr(out, name, getattr(self, name) + getattr(other, name))
        return out


def build_layout(name: str, rng: np.random.Generator) -> Layout:
    if name == "four_way_intersection":
        return four_way_intersection()
    if name == "multi_lane_road":
        return multi_lane_road(rng)
    raise ValueError(f"unknown simulator layout {name!r}; known: {LAYOUTS}")


def simulate_with_stats(seed: int, config: SimConfig | None = None) -> tuple[Scenario, SimStats]:
    """Run one scenario; returns it and the rule-event counts."""
    config = config or SimConfig()
    name = config.layouts[seed % len(config.layouts)]
    layout = build_layout(name, np.random.default_rng([seed, 1]))
    rate = config.intersection_spawn_rate if name == "four_way_intersection" else config.road_spawn_rate
    traffic = TrafficConfig(**{**asdict(config.traffic), "spawn_rate": rate})
    world = World(layout, traffic, seed, config.dt)
    for _ in range(round(config.warmup_s / config.dt)):
        world.step()

    sdv = _choose_sdv(world)
    sdv.red_light_runner = sdv.solid_line_crosser = False
    route = _route_lanes(world, sdv)
    world.counting = True
    steps = round(config.duration_s / config.dt)
    rows: dict[int, int] = {}
    records: list[tuple[int, int, np.ndarray]] = []
    states: dict[int, list] = {sig: [] for sig in layout.signals}
    for t in range(steps):
        for v in world.vehicles:
            row = rows.setdefault(v.vehicle_id, len(rows))
            records.append((row, t, np.array([*v.position, v.heading, *v.velocity, v.LENGTH, v.WIDTH])))
        for sig in layout.signals:
            states[sig].append(world.signal_states[sig])
        world.step()
    # signal_states holds the states of the step's start; record them for the recorded instants
    a = len(rows)
    data = np.zeros((a, steps, 7))
    valid = np.zeros((a, steps), dtype=bool)
    for row, t, values in records:
        data[row, t] = values
        valid[row, t] = True
    box = np.zeros((a, 2))
    for row in range(a):
        box[row] = data[row, valid[row].argmax(), 5:7]
    graph = layout.lane_graph()
    ids = {index: info.lane_id for index, info in layout.lanes.items()}
    scenario = Scenario(
        scenario_id=f"{name}-{seed}",
        source="highway_env",
        city=name,
        dt=config.dt,
        track_ids=[str(vid) for vid in rows],
        actor_types=np.full(a, ActorType.VEHICLE, dtype=np.int8),
        positions=data[..., 0:2].copy(),
        headings=data[..., 2].copy(),
        velocities=data[..., 3:5].copy(),
        box_sizes=box,
        valid=valid,
        sdv_index=rows[sdv.vehicle_id],
        lane_graph=graph,
        signal_states=signal_codes(states),
        sdv_route=tuple(ids[i] for i in route),
        violations=_violations(world.events, rows, steps, config, valid.shape),
    )
    return scenario, SimStats.from_events(world.events, world.t)


def _violations(
    events: list[tuple[str, int, dict]], rows: dict[int, int], steps: int, config: SimConfig, shape: tuple[int, int]
) -> dict[str, np.ndarray]:
    """The recorded steps at which a violator ran a red (its front crossed the stop line on red) or crossed a
    solid line, as ``Scenario.violations``."""
    out = {"red_light": np.zeros(shape, dtype=bool), "solid_line": np.zeros(shape, dtype=bool)}
    for kind, vid, info in events:
        label = {"red_entry": "red_light", "solid_crossing": "solid_line"}.get(kind)
        step = round(info["t"] / config.dt) - round(config.warmup_s / config.dt)
        if label is None or vid not in rows or not 0 <= step < steps:
            continue
        if info.get("runner") or info.get("crosser"):
            out[label][rows[vid], step] = True
    return out


def simulate(seed: int, config: SimConfig | None = None) -> Scenario:
    """One simulated scenario (source ``"highway_env"``), deterministic from ``seed`` and ``config``."""
    return simulate_with_stats(seed, config)[0]


def _choose_sdv(world: World):
    """A compliant vehicle entering the scene: on an approach (intersection) or early on the road."""
    lanes = world.layout.lanes
    if world.layout.phases:
        pool = [v for v in world.vehicles if lanes[v.lane_index].approach]
    else:
        pool = [v for v in world.vehicles if v.lane_index[0] in ("r0", "r1")]
    # the SDV obeys the rules; a violator turned compliant mid-way could be past the point of stopping
    pool = [v for v in pool if not (v.red_light_runner or v.solid_line_crosser)] or pool or list(world.vehicles)
    return pool[int(world.rng.integers(len(pool)))]


def _route_lanes(world: World, vehicle) -> list:
    """The lanes the vehicle plans to drive: its lane, the lane of its turn if it must still change, then
    the successors it will take."""
    route = [vehicle.lane_index]
    desired = vehicle.desired_lane_ids()
    lane = vehicle.lane_index
    if desired is not None and world.layout.lanes[lane].approach and lane[2] not in desired:
        nearest = min(desired, key=lambda i: abs(i - lane[2]))
        lane = (lane[0], lane[1], nearest)
        route.append(lane)
    while True:
        lane = vehicle.next_lane(lane)
        if lane is None or lane in route:
            return route
        route.append(lane)


def _simulate_seed(args: tuple[int, SimConfig]) -> Scenario:
    return simulate(*args)


def generate_scenarios(seeds: list[int], config: SimConfig | None = None, workers: int = 1) -> list[Scenario]:
    """``simulate`` over ``seeds`` in ``workers`` processes (same result as sequentially, same order)."""
    config = config or SimConfig()
    if workers <= 1:
        return [simulate(s, config) for s in seeds]
    with get_context("spawn").Pool(workers) as pool:
        return pool.map(_simulate_seed, [(s, config) for s in seeds])
