"""The SUMO networks as lane graphs: solid sections from lane permissions, signals, the traffic rules on them,
the OpenStreetMap import through the real netconvert, and clear errors for bad input."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf
from omegaconf.errors import ConfigKeyError

from rl_prior.config import schema
from rl_prior.data import ScenarioSource, load_all
from rl_prior.data.sumo import SumoConfig, SumoError, SumoNotInstalledError, build_layout, import_osm, load_network
from rl_prior.data.sumo.demand import write_routes
from rl_prior.data.sumo.lanegraph import network_lane_graph
from rl_prior.data.sumo.netfile import read_network
from rl_prior.data.sumo.networks import LAYOUTS, layout
from rl_prior.data.sumo.tools import binary, run_tool
from rl_prior.maps.lane_graph import MarkType, SignalState
from rl_prior.maps.priors import ScenarioPriors
from rl_prior.maps.rules import EdgeKind, apply_traffic_rules


@pytest.fixture(scope="module", params=[False, True], ids=["roads", "sidewalks"])
def grid(request):
    return load_network("grid3x2", sidewalks=request.param)


def _solid_lanes(ng) -> list[int]:
    net = ng.network
    return [
        ng.lane_ids[lid]
        for lid, lane in net.lanes.items()
        if not lane.internal and lane.change_left is not None and "passenger" not in lane.change_left
    ]


def test_turn_lane_sections_are_solid_and_the_rest_dashed(grid):
    """Every approach's turn-lane section forbids cars to change lanes (SUMO permissions) and reads as solid
    dividers; the open road between junctions is dashed. grid3x2: 3 x 2 junctions, 4 approaches each at the
    signalised ones and at the priority junction: 24 sections of 3 lanes."""
    solid = set(_solid_lanes(grid))
    g = grid.graph
    assert len(solid) == 72
    for lane in solid:
        seg = g.segments[lane]
        for side, nb in (("left", seg.left_neighbor), ("right", seg.right_neighbor)):
            if nb is not None:
                assert getattr(seg, f"{side}_mark") is MarkType.SOLID_WHITE
    dashed = [
        s for s in g.segments.values() if not s.is_intersection and s.id not in solid and s.left_neighbor is not None
    ]
    assert dashed and all(s.left_mark is MarkType.DASHED_WHITE for s in dashed)


def test_solid_line_pruning_from_lane_permissions(grid):
    """The lane-infraction rule removes every lane change out of a solid section and keeps those out of dashed
    lanes; a vehicle in a solid section cannot reach its neighbour lane."""
    edges = apply_traffic_rules(grid.graph)
    solid = _solid_lanes(grid)
    assert all(e.kind is EdgeKind.SUCCESSOR for lane in solid for e in edges[lane])
    dashed = [s.id for s in grid.graph.segments.values() if s.left_mark is MarkType.DASHED_WHITE]
    assert all(any(e.kind is EdgeKind.LEFT for e in edges[lane]) for lane in dashed)
    seg = grid.graph.segments[next(lane for lane in solid if grid.graph.segments[lane].left_neighbor is not None)]
    pos, heading = _pose_on(seg, 5.0)
    reach = ScenarioPriors(grid.graph, {}).actor(pos, heading, 4.5, 1.8, 8.0).reachable_lanes
    assert seg.id in reach and seg.left_neighbor not in reach


def _pose_on(seg, from_end_m: float) -> tuple[np.ndarray, float]:
    """A point ``from_end_m`` before the end of the lane's centerline and the heading there."""
    c = seg.centerline
    d = c[-1] - c[-2]
    u = d / np.linalg.norm(d)
    return c[-1] - u * from_end_m, float(np.arctan2(u[1], u[0]))


def test_red_light_prunes_the_lanes_past_the_stop_line(grid):
    """A vehicle at the stop line of a signalised approach: its path across the junction (the lane its signal
    governs) is reachable on green and pruned on red, for every signalised straight link of the network."""
    g = grid.graph
    checked = 0
    for (tls, _), sig in grid.signal_ids.items():
        target = g.signals[sig].governed_lanes[0]
        approach = [p for p in g.segments[target].predecessors if not g.segments[p].is_intersection]
        if len(approach) != 1 or len(g.segments[approach[0]].successors) != 1:
            continue  # a lane with one way on: what is reachable is decided by this signal alone
        pos, heading = _pose_on(g.segments[approach[0]], 2.0)
        states = {s: SignalState.GREEN for s in g.signals}
        green = ScenarioPriors(g, states).actor(pos, heading, 4.5, 1.8, 5.0).reachable_lanes
        states[sig] = SignalState.RED
        red = ScenarioPriors(g, states).actor(pos, heading, 4.5, 1.8, 5.0).reachable_lanes
        assert target in green and target not in red, tls
        assert not (red - green)
        checked += 1
    assert checked >= 10


def test_signals_and_an_unsignalised_junction(grid):
    """Five signalised junctions with protected left phases (phases where only left-turn links are green: the
    two opposing lefts), the sixth (B1) a priority junction with no signal."""
    tls = {t for t, _ in grid.signal_ids}
    assert tls == {"A0", "A1", "B0", "C0", "C1"}
    assert grid.network.node_types["B1"] == "priority"
    text = Path(grid.network.path).read_text()
    left = {c.link_index for c in grid.network.connections if c.tl == "A0" and c.direction == "l"}
    phases = [p.get("state") for p in ET.fromstring(text).find("tlLogic[@id='A0']").iter("phase")]
    protected = [g for g in ({i for i, ch in enumerate(p) if ch == "G"} for p in phases) if g and g <= left]
    assert len(protected) == 2 and protected[0] | protected[1] == left


def test_default_layouts_build_the_same_network_twice(tmp_path):
    """Same layout, same network, with or without sidewalks: everything after netconvert's header comment (its
    time and paths)."""
    a = build_layout("grid2x2", tmp_path / "a").read_text().split("-->", 1)[1]
    b = build_layout("grid2x2", tmp_path / "b").read_text().split("-->", 1)[1]
    assert a == b and "<tlLogic" in a
    a = build_layout("grid2x2", tmp_path / "c", sidewalks=True).read_text().split("-->", 1)[1]
    b = build_layout("grid2x2", tmp_path / "d", sidewalks=True).read_text().split("-->", 1)[1]
    assert a == b and 'function="crossing"' in a


def test_a_scaled_layout_has_its_junctions_that_much_farther_apart(tmp_path):
    """``"grid3x2*2"``: the real netgenerate puts its junctions 240 m apart (120 unscaled) and its arms' ends
    180 m out (90); signals, lanes and the turn-lane section as the layout's."""

    def junctions(name: str) -> dict[str, np.ndarray]:
        root = ET.parse(build_layout(name, tmp_path / name.replace("*", "_"))).getroot()
        return {j.get("id"): np.array([float(j.get("x")), float(j.get("y"))]) for j in root.iter("junction")}

    for name, block, arm in (("grid3x2", 120.0, 90.0), ("grid3x2*2", 240.0, 180.0), ("grid3x2*1.5", 180.0, 135.0)):
        xy = junctions(name)
        assert np.linalg.norm(xy["B0"] - xy["A0"]) == pytest.approx(block, abs=0.01)
        assert np.linalg.norm(xy["A1"] - xy["A0"]) == pytest.approx(block, abs=0.01)
        west = min(p[0] for p in xy.values())  # the western arms' ends
        assert xy["A0"][0] - west == pytest.approx(arm, abs=0.01)
    scaled = layout("grid3x2*2")
    base = LAYOUTS["grid3x2"]
    assert (scaled.signals, scaled.lanes, scaled.speed, scaled.turn_lane_m) == (
        base.signals,
        base.lanes,
        base.speed,
        base.turn_lane_m,
    )
    assert layout("grid2x2") is LAYOUTS["grid2x2"]
    for bad in ("grid3x2*0", "grid3x2*-1", "grid3x2*x", "grid3x2*nan"):
        with pytest.raises(SumoError, match="the scale after"):
            layout(bad)
    with pytest.raises(SumoError, match="unknown SUMO layout 'nope\\*2'"):
        layout("nope*2")


OSM = """<?xml version="1.0" encoding="UTF-8"?>
<osm version="0.6" generator="rl_prior test">
{nodes}
 <way id="100"><nd ref="1"/><nd ref="0"/><nd ref="2"/>
  <tag k="highway" v="primary"/><tag k="lanes" v="4"/><tag k="name" v="East-West"/></way>
 <way id="101"><nd ref="3"/><nd ref="0"/><nd ref="4"/>
  <tag k="highway" v="secondary"/><tag k="lanes" v="2"/><tag k="name" v="North-South"/></way>
</osm>
"""


def _osm_file(path: Path) -> Path:
    lat, lon, d = 52.52, 13.40, 0.0025
    pts = {0: (lat, lon), 1: (lat, lon - 1.6 * d), 2: (lat, lon + 1.6 * d), 3: (lat + d, lon), 4: (lat - d, lon)}
    nodes = "\n".join(
        f' <node id="{i}" lat="{a:.6f}" lon="{b:.6f}">'
        + ('<tag k="highway" v="traffic_signals"/>' if i == 0 else "")
        + "</node>"
        for i, (a, b) in pts.items()
    )
    path.write_text(OSM.format(nodes=nodes))
    return path


def test_osm_import_through_netconvert(tmp_path):
    """A four-arm crossing of a 4-lane and a 2-lane road with a signal, written as OSM XML, imported by the real
    netconvert: a lane graph with 2-lane approaches, a signal per link, and traffic simulated on it."""
    net_file = import_osm(_osm_file(tmp_path / "crossing.osm"), tmp_path / "crossing.net.xml")
    ng = network_lane_graph(read_network(net_file))
    roads = [lanes for _, _, lanes in ng.network.edges.values()]
    assert sorted(len(lanes) for lanes in roads) == [1, 1, 1, 1, 2, 2, 2, 2]
    assert len(ng.graph.signals) >= 8 and {t for t, _ in ng.signal_ids} != set()
    cfg = SumoConfig(network_files=(str(net_file),), warmup_s=30.0, scenarios_per_simulation=2, sdvs_per_window=1)
    scenarios, failures = load_all(ScenarioSource("sumo", num_scenarios=2, sumo=cfg))
    assert len(scenarios) + len(failures) == 2 and scenarios
    s = scenarios[0]
    assert s.source == "sumo" and s.city == "crossing" and s.num_tracks >= 3


def test_bad_input_errors(tmp_path, monkeypatch):
    with pytest.raises(SumoError, match="no such file"):
        read_network(tmp_path / "missing.net.xml")
    (tmp_path / "broken.net.xml").write_text("<net><edge id='a'")
    with pytest.raises(SumoError, match="not valid XML"):
        read_network(tmp_path / "broken.net.xml")
    with pytest.raises(SumoError, match="unknown SUMO layout 'nope'"):
        build_layout("nope", tmp_path)
    (tmp_path / "empty.osm").write_text('<osm version="0.6"><node id="1" lat="0" lon="0"/></osm>')
    with pytest.raises(SumoError, match="empty.osm"):
        import_osm(tmp_path / "empty.osm", tmp_path / "empty.net.xml")
    with pytest.raises(ConfigKeyError, match="turn_lefts"):  # the training config's data.sumo is SumoConfig
        OmegaConf.merge(schema(), OmegaConf.from_dotlist(["data.sumo.turn_lefts=0.3"]))
    monkeypatch.setenv("SUMO_HOME", str(tmp_path))
    with pytest.raises(SumoNotInstalledError, match="netgenerate"):
        binary("netgenerate")


def test_a_network_without_a_way_in_has_no_route(tmp_path):
    """A one-way ring built from plain node/edge XML by netconvert: every road is fed by another, so no route
    can enter it; the demand says so, naming the network."""
    (tmp_path / "ring.nod.xml").write_text(
        '<nodes><node id="a" x="0" y="0"/><node id="b" x="100" y="0"/><node id="c" x="50" y="80"/></nodes>'
    )
    (tmp_path / "ring.edg.xml").write_text(
        '<edges><edge id="ab" from="a" to="b" numLanes="1"/><edge id="bc" from="b" to="c" numLanes="1"/>'
        '<edge id="ca" from="c" to="a" numLanes="1"/></edges>'
    )
    net = tmp_path / "ring.net.xml"
    run_tool(
        "netconvert",
        ["-n", str(tmp_path / "ring.nod.xml"), "-e", str(tmp_path / "ring.edg.xml"), "-o", str(net)],
        "ring",
    )
    with pytest.raises(SumoError, match="ring.net.xml: no entry road"):
        write_routes(read_network(net), SumoConfig(), 0, 60.0, tmp_path / "ring.rou.xml")


def test_a_bad_network_is_skipped_and_counted(tmp_path):
    """Scenarios of a network SUMO cannot use fail with the file named, are skipped and counted."""
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<additional/>")
    scenarios, failures = load_all(ScenarioSource("sumo", num_scenarios=2, sumo=SumoConfig(network_files=(str(bad),))))
    assert scenarios == [] and len(failures) == 2
    assert all("bad.net.xml" in f.error and "SumoError" in f.error for f in failures)
