"""A real city network: a real OpenStreetMap extract of central Helsinki (``tests/data/osm``, ODbL) through
``import_osm`` and the real netconvert and SUMO. Routes keep to every lane's permissions and to the connections
(turn restrictions), demand scales with the network's lane kilometres, a vehicle SUMO cannot insert is dropped
and counted, and the scenarios become samples."""

from __future__ import annotations

import gzip
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from rl_prior.data import SampleConfig, build_samples
from rl_prior.data.sumo import SumoConfig, SumoError, import_osm, load_network
from rl_prior.data.sumo.demand import KINDS, edge_moves, entry_rates, motor_lane_km, write_routes
from rl_prior.data.sumo.generate import simulate
from rl_prior.data.sumo.lanegraph import network_lane_graph
from rl_prior.data.sumo.netfile import SumoNetwork, read_network
from rl_prior.data.sumo.simulation import run_simulation

OSM = Path(__file__).parent / "osm" / "helsinki.osm.gz"


@pytest.fixture(scope="module")
def city(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return import_osm(OSM, tmp_path_factory.mktemp("city") / "helsinki.net.xml")


def _classes(net: SumoNetwork, edge: str) -> set[str]:
    return {c for c in ("passenger", "bicycle", "bus") for ln in net.edges[edge][2] if net.lanes[ln].permits(c)}


def _route_ok(net: SumoNetwork, vclass: str, route: list[str]) -> bool:
    """Every step of ``route`` over a connection whose lanes (from, via, to) all permit ``vclass``, and the
    first road with a lane it may depart on: checked on the network file's connections, not ``edge_moves``."""
    if not any(net.lanes[ln].permits(vclass) for ln in net.edges[route[0]][2]):
        return False
    for a, b in zip(route, route[1:], strict=False):
        if not any(
            net.lanes[c.from_lane].edge == a
            and net.lanes[c.to_lane].edge == b
            and all(net.lanes[ln].permits(vclass) for ln in (c.from_lane, c.via, c.to_lane) if ln in net.lanes)
            for c in net.connections
        ):
            return False
    return True


def test_the_extract_is_a_city_with_mixed_permissions(city):
    """The shipped extract is what the tests need: signalised junctions, roads closed to bicycles, bicycle-only
    lanes, and movements open to cars but not to cyclists (so permission-blind routing would go wrong)."""
    net = read_network(city)
    assert sum(t == "traffic_light" for t in net.node_types.values()) >= 5
    assert len(net.edges) >= 50
    assert any("bicycle" not in _classes(net, e) and "passenger" in _classes(net, e) for e in net.edges)
    assert any(not lane.internal and lane.allow == frozenset({"bicycle"}) for lane in net.lanes.values())
    blind, cyclist = edge_moves(net), edge_moves(net, "bicycle")
    count = lambda moves: sum(len(t) for m in moves.values() for t in m.values())  # noqa: E731
    assert count(cyclist) < count(blind)


def test_routes_respect_lane_permissions_and_connections(city, tmp_path):
    net = read_network(city)
    cfg = SumoConfig(network_files=(str(city),), bicycle_share=0.3)
    write_routes(net, cfg, 0, 300.0, tmp_path / "city.rou.xml")
    root = ET.parse(tmp_path / "city.rou.xml").getroot()
    vclass = {t.get("id"): t.get("vClass") for t in root.iter("vType")}
    by_class: dict[str, int] = {}
    for v in root.iter("vehicle"):
        route = v.find("route").get("edges").split()
        assert _route_ok(net, vclass[v.get("type")], route), (v.get("id"), vclass[v.get("type")], route)
        by_class[vclass[v.get("type")]] = by_class.get(vclass[v.get("type")], 0) + 1
    assert by_class.get("bicycle", 0) >= 20 and by_class["passenger"] >= 100


def test_demand_is_per_lane_km_on_a_user_network(city, tmp_path):
    """On a user network the vehicles demanded are ``entry_rate_per_lane_km`` x lane-km x time (Poisson), not a
    rate per entry road, shared among entry roads by their car lanes; on the fixed layouts the knob changes
    nothing."""
    net = read_network(city)
    for rate in (0.1, 0.4):
        cfg = SumoConfig(network_files=(str(city),), entry_rate_per_lane_km=rate)
        n = write_routes(net, cfg, 0, 600.0, tmp_path / "r.rou.xml")
        expected = rate * motor_lane_km(net) * 600.0
        assert abs(n - expected) < 4 * np.sqrt(expected), (rate, n, expected)
    cfg = SumoConfig(network_files=(str(city),))
    entries = sorted(e for e in net.edges if edge_moves(net)[e])  # any roads, as entry_rates takes them
    rates = entry_rates(net, cfg, entries)
    assert sum(rates.values()) == pytest.approx(cfg.entry_rate_per_lane_km * motor_lane_km(net))
    lanes = {e: sum(net.lanes[ln].permits("passenger") for ln in net.edges[e][2]) for e in entries}
    assert len(set(lanes.values())) > 1  # roads of different widths among them
    for e in entries:
        assert rates[e] / lanes[e] == pytest.approx(rates[entries[0]] / lanes[entries[0]])
    grid = load_network("grid3x2").network
    texts = []
    for rate in (0.1, 0.4):
        write_routes(grid, SumoConfig(entry_rate_per_lane_km=rate), 0, 120.0, tmp_path / "g.rou.xml")
        texts.append((tmp_path / "g.rou.xml").read_bytes())
    assert texts[0] == texts[1]
    with pytest.raises(ValueError, match="entry_rate_per_lane_km"):
        SumoConfig(entry_rate_per_lane_km=0.0)


def test_a_vehicle_sumo_cannot_insert_is_dropped_and_counted(city, tmp_path):
    """A cyclist sent onto a road closed to bicycles (what permission-blind demand did): SUMO drops it, the run
    goes on, the drop is counted and the car beside it is recorded."""
    ng = network_lane_graph(read_network(city))
    net = ng.network
    closed = next(e for e in sorted(net.edges) if "bicycle" not in _classes(net, e) and edge_moves(net)[e])
    open_ = next(e for e in sorted(net.edges) if "passenger" in _classes(net, e) and edge_moves(net, "passenger")[e])
    routes = tmp_path / "bad.rou.xml"
    routes.write_text(
        "<routes>"
        '<vType id="bicycle" vClass="bicycle"/><vType id="car" vClass="passenger"/>'
        f'<vehicle id="bike" type="bicycle" depart="0.0"><route edges="{closed}"/></vehicle>'
        f'<vehicle id="car" type="car" depart="0.0" departLane="best"><route edges="{open_}"/></vehicle>'
        "</routes>"
    )
    rec = run_simulation(ng, routes, 0, 50, 0.1)
    assert rec.counts["vehicles_dropped"] == 1
    assert [t.vehicle_id for t in rec.tracks] == ["car"]


def test_city_scenarios_from_the_default_demand_become_samples(city):
    """The default config on the city: no failed simulation, no vehicle dropped, every scenario made, samples
    built from them."""
    cfg = SumoConfig(network_files=(str(city),), scenarios_per_simulation=2, sdvs_per_window=3)
    result = simulate(0, cfg)
    made = [s for s in result.scenarios if not isinstance(s, str)]
    assert len(made) == len(result.scenarios) == 6, [s for s in result.scenarios if isinstance(s, str)]
    assert result.counts["vehicles_dropped"] == 0 and result.counts["vehicles_demanded"] > 50
    assert {"vehicles_not_inserted_at_end", "vehicles_teleported"} <= set(result.counts)
    kinds = {k for s in made for k in s.actor_types.tolist()}
    assert KINDS["car"].actor_type in kinds
    _, counts = build_samples(made[0], SampleConfig())
    assert counts.samples > 0


def _extent_m(net_file: Path) -> tuple[float, float]:
    """Width and height (m) of a network's roads: netconvert's ``convBoundary``."""
    x0, y0, x1, y1 = map(float, ET.parse(net_file).getroot().find("location").get("convBoundary").split(","))
    return x1 - x0, y1 - y0


def test_import_osm_crops_to_a_boundary(city, tmp_path):
    """``boundary`` keeps the roads inside a lon/lat box (about 333 m x 334 m here): fewer roads, spanning the
    box and no more than the roads crossing its edge reach out of it; the full extract spans about 650 m."""
    box = (24.940, 60.1675, 24.946, 60.1705)
    cropped = import_osm(OSM, tmp_path / "crop.net.xml", boundary=box)
    assert 5 <= len(read_network(cropped).edges) < len(read_network(city).edges) // 2
    width, height = _extent_m(cropped)
    assert 250 < width < 333 + 100 and 250 < height < 334 + 100, (width, height)
    assert min(_extent_m(city)) > 600
    with pytest.raises(SumoError, match="boundary"):
        import_osm(OSM, tmp_path / "bad.net.xml", boundary=(1.0, 1.0, 0.0, 0.0))


def test_training_runs_on_the_city_network(city, tiny_config):
    """Two training steps and the evaluation on the city's scenarios, through the config path a user takes
    (``data.sumo.network_files``), with the default demand."""
    from rl_prior.training.loop import train

    result = train(tiny_config(f"data.sumo.network_files=[{city}]", "optim.steps=2", "log_every=1"))
    assert len(result.history) == 2 and all(np.isfinite(row["loss"]) for row in result.history)


def _osm_way(edge: str) -> str:
    """The OSM way a netconvert edge starts from (``-`` for the way's reverse direction, ``#n`` for a piece)."""
    return re.sub(r"#\d+$", "", edge.removeprefix("-"))


ONLY = {"only_straight_on": {"s"}, "only_left_turn": {"l", "L"}, "only_right_turn": {"r", "R"}}


def test_routes_keep_to_the_osm_turn_restrictions(city, tmp_path):
    """The extract's ``only_*`` turn restrictions (OSM relations: from way, via node, to way): a route that
    enters the junction from the restricted road always leaves it by the movement the restriction names
    (straight on, left), though the junction has other roads out of it (checked where it has)."""
    root = ET.parse(gzip.open(OSM)).getroot()
    net = read_network(city)
    write_routes(net, SumoConfig(network_files=(str(city),)), 0, 600.0, tmp_path / "r.rou.xml")
    routes = [v.find("route").get("edges").split() for v in ET.parse(tmp_path / "r.rou.xml").getroot().iter("vehicle")]
    direction: dict[tuple[str, str], set[str]] = {}
    for c in net.connections:
        if not c.from_lane.startswith(":"):
            direction.setdefault((net.lanes[c.from_lane].edge, net.lanes[c.to_lane].edge), set()).add(c.direction)
    checked = 0
    for rel in root.iter("relation"):
        kind = {t.get("k"): t.get("v") for t in rel.iter("tag")}.get("restriction")
        roles = {m.get("role"): m.get("ref") for m in rel.iter("member")}
        if kind not in ONLY:
            continue
        for edge, (_, junction, _) in net.edges.items():
            if _osm_way(edge) != roles["from"] or roles["via"] not in junction.split("_"):
                continue
            if (
                len(
                    {b for (a, b) in direction if a == edge}
                    | {e for e, (a, _, _) in net.edges.items() if a == junction}
                )
                < 2
            ):
                continue  # nothing else to take there (the other roads are outside the extract)
            nexts = {r[i + 1] for r in routes for i in range(len(r) - 1) if r[i] == edge}
            assert nexts and all(direction[edge, n] <= ONLY[kind] for n in nexts), (edge, kind, nexts)
            checked += 1
    assert checked >= 2
