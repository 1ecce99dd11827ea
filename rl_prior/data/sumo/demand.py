"""Traffic demand for a network: vehicle types (cars, trucks, buses, cyclists; red-light runners and
solid-line crossers as their own types) and one explicit route per vehicle, and pedestrians walking between
random sidewalks (``draw_walks``), written as a SUMO route file.

Routes are drawn here (not by a SUMO router) so the turning share is what the config says: from an entry road
(one no connection leads into) the route takes, at every junction, a left turn with probability ``turn_left``,
a right turn with ``turn_right`` and straight on otherwise, among the movements the junction offers the
vehicle's class (the shares renormalised), until it reaches an exit road. A movement is offered to a class when
a connection joins a lane it may use to a lane it may use (SUMO's lane permissions); a turn restriction is a
connection netconvert left out, so routes respect both. Each vehicle's kind is drawn from the mix among the
kinds that may enter at its entry road (a cyclist never starts on a road closed to bicycles). Departures are
Poisson per entry road, at ``entry_rate`` on the fixed layouts and, on a user network, at
``entry_rate_per_lane_km`` times its motor-lane kilometres shared among its entry roads (``entry_rates``).

Violators (motor vehicles only): a *red-light runner* type has ``jmDriveAfterRedTime`` far beyond any red
phase and, in the simulation, a speed mode that disregards red lights (``simulation.RUNNER_SPEED_MODE``), so
it drives through the reds it meets at the head of its lane; a *solid-line crosser* type drives as vehicle
class ``SOLID_LINE_CROSSER_CLASS``, the only class a solid divider lets change lanes, and changes lanes late
(``lcStrategic`` below 1) and, entering a solid section, is sent across its divider (``vehicle.changeLane``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rl_prior.data.scenario import ActorType
from rl_prior.data.sumo.config import LAYOUT_MIN_GAP, SumoConfig
from rl_prior.data.sumo.netfile import SumoNetwork
from rl_prior.data.sumo.networks import SOLID_LINE_CROSSER_CLASS
from rl_prior.data.sumo.tools import SumoError


@dataclass(frozen=True)
class VehicleKind:
    vclass: str
    actor_type: ActorType
    length: float
    width: float
    max_speed: float
    motor: bool = True


KINDS: dict[str, VehicleKind] = {
    "car": VehicleKind("passenger", ActorType.VEHICLE, 4.5, 1.8, 50.0),
    "truck": VehicleKind("truck", ActorType.VEHICLE, 8.0, 2.4, 25.0),
    "bus": VehicleKind("bus", ActorType.BUS, 12.0, 2.5, 25.0),
    "bicycle": VehicleKind("bicycle", ActorType.CYCLIST, 1.7, 0.65, 5.5, motor=False),
}
PEDESTRIAN = "pedestrian"  # the persons' type (walking at SUMO's pedestrian speeds, about 1.4 m/s)
ACTOR_KINDS: dict[str, VehicleKind] = {
    **KINDS,
    PEDESTRIAN: VehicleKind("pedestrian", ActorType.PEDESTRIAN, 0.5, 0.6, 1.4, False),
}
RUNNER, CROSSER = "runner", "crosser"
_TURN = {"l": "left", "L": "left", "r": "right", "R": "right", "s": "straight"}


def type_id(kind: str, runner: bool, crosser: bool) -> str:
    return "_".join([kind] + [RUNNER] * runner + [CROSSER] * crosser)


def parse_type_id(vtype: str) -> tuple[str, bool, bool]:
    """``(kind, red-light runner, solid-line crosser)`` of a type written by ``write_routes`` (a key of
    ``ACTOR_KINDS``)."""
    parts = vtype.split("_")
    return parts[0], RUNNER in parts[1:], CROSSER in parts[1:]


def edge_moves(net: SumoNetwork, vclass: str | None = None) -> dict[str, dict[str, list[str]]]:
    """Edge -> movement (left / straight / right) -> the edges it leads to (turnarounds left out); with
    ``vclass``, only over connections whose lanes (from, across the junction, to) that class may use."""
    moves: dict[str, dict[str, list[str]]] = {e: {} for e in net.edges}
    for c in net.connections:
        if c.from_lane.startswith(":") or c.direction not in _TURN:
            continue
        if vclass is not None and not all(
            net.lanes[ln].permits(vclass) for ln in (c.from_lane, c.via, c.to_lane) if ln in net.lanes
        ):
            continue
        src, dst = net.lanes[c.from_lane].edge, net.lanes[c.to_lane].edge
        targets = moves[src].setdefault(_TURN[c.direction], [])
        if dst not in targets:
            targets.append(dst)
    return moves


def draw_route(
    moves: dict[str, dict[str, list[str]]], start: str, rng: np.random.Generator, cfg: SumoConfig, left: bool
) -> list[str]:
    route = [start]
    share = {"left": cfg.turn_left if left else 0.0, "right": cfg.turn_right}
    share["straight"] = 1.0 - cfg.turn_left - cfg.turn_right
    while len(route) < cfg.max_route_edges:
        options = moves[route[-1]]
        if not options:
            return route
        names = sorted(options)
        p = np.array([share[n] for n in names]) + 1e-9
        move = names[int(rng.choice(len(names), p=p / p.sum()))]
        targets = options[move]
        nxt = targets[int(rng.integers(len(targets)))]
        if nxt in route:
            return route
        route.append(nxt)
    return route


def draw_walks(net: SumoNetwork, cfg: SumoConfig, seed: int, end_s: float, junctions: int) -> list[tuple]:
    """Pedestrians: Poisson departures at ``cfg.pedestrian_rate * junctions`` per second, each ``(depart,
    from sidewalk edge, to another)`` (SUMO routes the walk over sidewalks, walking areas and crossings);
    none on a network without sidewalks."""
    sidewalks = sorted(
        e
        for e, (_, _, lanes) in net.edges.items()
        if any(net.lanes[ln].permits("pedestrian") and not net.lanes[ln].permits("passenger") for ln in lanes)
    )
    rate = cfg.pedestrian_rate * junctions
    if rate <= 0 or len(sidewalks) < 2:
        return []
    rng = np.random.default_rng([seed, 9])  # its own stream: the vehicles' demand does not depend on it
    walks = []
    t = rng.exponential(1.0 / rate)
    while t < end_s:
        a, b = rng.choice(len(sidewalks), 2, replace=False)
        walks.append((round(t, 1), sidewalks[a], sidewalks[b]))
        t += rng.exponential(1.0 / rate)
    return walks


def motor_lane_km(net: SumoNetwork) -> float:
    """Kilometres of lane passenger cars may use on the network's roads (junction paths left out)."""
    return (
        sum(
            float(np.linalg.norm(np.diff(net.lanes[ln].shape, axis=0), axis=1).sum())
            for _, _, lanes in net.edges.values()
            for ln in lanes
            if net.lanes[ln].permits("passenger")
        )
        / 1000.0
    )


def entry_rates(net: SumoNetwork, cfg: SumoConfig, entries: list[str]) -> dict[str, float]:
    """Vehicles per second entering at each of the ``entries``: ``cfg.entry_rate`` each on the fixed layouts
    (or when ``entry_rate_per_lane_km`` is None); on a user network the network's motor-lane kilometres times
    ``entry_rate_per_lane_km``, shared among its entry roads in proportion to their car lanes (a one-lane
    side street gets half a two-lane avenue's), so a city with hundreds of entry roads is not flooded."""
    if not cfg.network_files or cfg.entry_rate_per_lane_km is None:
        return dict.fromkeys(entries, cfg.entry_rate)
    lanes = {e: sum(net.lanes[ln].permits("passenger") for ln in net.edges[e][2]) for e in entries}
    total = cfg.entry_rate_per_lane_km * motor_lane_km(net)
    return {e: total * n / sum(lanes.values()) for e, n in lanes.items()}


def write_routes(net: SumoNetwork, cfg: SumoConfig, seed: int, end_s: float, path: Path, junctions: int = 0) -> int:
    """Draw the demand of one simulation into ``path`` (vehicles; pedestrians, ``draw_walks``, on a network
    with ``junctions`` junctions); returns the number of vehicles. Every route keeps to the lanes and
    connections its vehicle's class may use. A network with no entry road or no route out of it raises
    ``SumoError``."""
    moves = edge_moves(net)
    classes = {k.vclass for k in KINDS.values()} | {SOLID_LINE_CROSSER_CLASS}
    moves_of = {c: edge_moves(net, c) for c in sorted(classes)}
    fed = {d for m in moves.values() for ts in m.values() for d in ts}
    entries = sorted(
        e
        for e in net.edges
        if e not in fed and moves[e] and any(net.lanes[ln].permits("passenger") for ln in net.edges[e][2])
    )
    if not entries:
        raise SumoError(f"SUMO network {net.path}: no entry road (every road is fed by another)")

    def enters(vclass: str, edge: str) -> bool:  # may depart on the edge and leave it
        return bool(moves_of[vclass][edge]) and any(net.lanes[ln].permits(vclass) for ln in net.edges[edge][2])

    rates = entry_rates(net, cfg, entries)
    rng = np.random.default_rng([seed, 7])
    mix = np.array([cfg.car_share, cfg.truck_share, cfg.bus_share, cfg.bicycle_share])
    vehicles = []
    for edge in entries:
        allowed = [k for k in KINDS if enters(KINDS[k].vclass, edge)]
        p = np.array([m for k, m in zip(KINDS, mix, strict=True) if k in allowed])
        if not p.sum() > 0:
            continue  # no kind of the mix may enter here (a road only cyclists may leave, cyclists off)
        can_cross = enters(SOLID_LINE_CROSSER_CLASS, edge)
        t = rng.exponential(1.0 / rates[edge])
        while t < end_s:
            kind = allowed[int(rng.choice(len(allowed), p=p / p.sum()))]
            motor = KINDS[kind].motor
            runner = motor and bool(rng.random() < cfg.red_light_runner_fraction)
            crosser = motor and bool(rng.random() < cfg.solid_line_crosser_fraction) and can_cross
            vclass = SOLID_LINE_CROSSER_CLASS if crosser else KINDS[kind].vclass
            route = draw_route(moves_of[vclass], edge, rng, cfg, left=motor)
            vehicles.append((round(t, 1), edge, type_id(kind, runner, crosser), route))
            t += rng.exponential(1.0 / rates[edge])
    if not any(len(v[3]) > 1 for v in vehicles):
        raise SumoError(f"SUMO network {net.path}: no route leaves any entry road")
    vehicles.sort(key=lambda v: (v[0], v[1]))
    root = ET.Element("routes")
    for kind, k in KINDS.items():
        for runner in (False, True):
            for crosser in (False, True):
                attrs = {
                    "id": type_id(kind, runner, crosser),
                    "vClass": SOLID_LINE_CROSSER_CLASS if crosser else k.vclass,
                    "length": str(k.length),
                    "width": str(k.width),
                    "maxSpeed": str(k.max_speed),
                    # cyclists keep the layouts' 2 m standstill gap and SUMO's bicycle driving
                    **(cfg.driver.vtype_attributes() if k.motor else {"minGap": str(LAYOUT_MIN_GAP)}),
                }
                if crosser:
                    attrs.update(lcStrategic="0.3", lcCooperative="0.2")
                if runner:
                    attrs.update(jmDriveAfterRedTime="1000", jmDriveAfterYellowTime="1000")
                ET.SubElement(root, "vType", attrs)
    walks = draw_walks(net, cfg, seed, end_s, junctions)
    if walks:
        walker = ACTOR_KINDS[PEDESTRIAN]
        ET.SubElement(
            root, "vType", id=PEDESTRIAN, vClass=walker.vclass, length=str(walker.length), width=str(walker.width)
        )
    departures = []  # SUMO reads them in order of departure
    for n, (t, _, vtype, route) in enumerate(vehicles):
        v = ET.Element("vehicle", id=f"v{n}", type=vtype, depart=f"{t:.1f}", departLane="best", departSpeed="max")
        ET.SubElement(v, "route", edges=" ".join(route))
        departures.append((t, 0, n, v))
    for n, (t, start, end) in enumerate(walks):
        p = ET.Element("person", id=f"p{n}", type=PEDESTRIAN, depart=f"{t:.1f}", departPos="random")
        ET.SubElement(p, "walk", {"from": start, "to": end, "arrivalPos": "random"})
        departures.append((t, 1, n, p))
    root.extend(element for *_, element in sorted(departures, key=lambda d: d[:3]))
    ET.ElementTree(root).write(path)
    return len(vehicles)
