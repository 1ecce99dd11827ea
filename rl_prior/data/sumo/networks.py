"""Road networks from SUMO's own tools: the fixed, versioned default layouts and the OpenStreetMap import.

A generated layout is built in three runs of SUMO's tools:

1. ``netgenerate`` draws the topology (grid, spider or random) with multi-lane roads, one dedicated left-turn
   lane per approach (``--turn-lanes``: the last ``turn_lane_m`` before a junction are a separate edge with one
   more lane), fixed-time signals at the listed junctions (``--tls.set``; the rest are priority junctions,
   unsignalised) and netconvert's protected left phase (``--tls.left-green.time``);
2. ``netconvert --plain-output-prefix`` writes the network back as plain node/edge/connection/signal XML;
3. the turn-lane edge of every approach gets solid dividers: its lanes' ``changeLeft``/``changeRight`` allow
   only ``SOLID_LINE_CROSSER_CLASS``, so every other vehicle keeps its lane before the stop line (SUMO
   enforces it; the lane graph reads these permissions as solid markings); ``netconvert`` builds the net.

``LAYOUTS`` is the fixed set; ``NETWORK_VERSION`` names it (bump on any change, it is in the cache key).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path

from rl_prior.data.sumo.tools import SumoError, run_tool

NETWORK_VERSION = 1
# The vehicle class a solid-line crosser drives as: the only class a solid divider lets change lanes.
SOLID_LINE_CROSSER_CLASS = "custom1"


@dataclass(frozen=True)
class Layout:
    """One generated network: ``netgenerate`` arguments and the junctions left without signals."""

    name: str
    generator: tuple[str, ...]  # netgenerate arguments for the topology
    lanes: int = 2  # lanes per direction on the open road
    speed: float = 13.89  # m/s (50 km/h)
    turn_lane_m: float = 45.0  # the solid section before the stop line, with the extra left-turn lane
    signals: tuple[str, ...] = ()  # junction ids with traffic lights (empty: netconvert's guess)
    left_green_s: int = 8  # protected left phase


LAYOUTS: dict[str, Layout] = {
    # 3 x 2 junctions 120 m apart with 90 m arms; B1 (centre top) is an unsignalised priority junction.
    "grid3x2": Layout(
        "grid3x2",
        (
            "--grid",
            "--grid.x-number",
            "3",
            "--grid.y-number",
            "2",
            "--grid.length",
            "120",
            "--grid.attach-length",
            "90",
        ),
        signals=("A0", "A1", "B0", "C0", "C1"),
    ),
    # 2 x 2 junctions 150 m apart, three lanes per direction, all signalised.
    "grid2x2": Layout(
        "grid2x2",
        ("--grid", "--grid.number", "2", "--grid.length", "150", "--grid.attach-length", "100"),
        lanes=3,
        signals=("A0", "A1", "B0", "B1"),
    ),
    # a spider web: 5 arms, 2 rings 140 m apart, no centre node (signals guessed by netconvert)
    "spider": Layout(
        "spider",
        (
            "--spider",
            "--spider.arm-number",
            "5",
            "--spider.circle-number",
            "2",
            "--spider.space-radius",
            "140",
            "--spider.omit-center",
            "--spider.attach-length",
            "100",
        ),
    ),
}
DEFAULT_LAYOUTS: tuple[str, ...] = ("grid3x2", "grid2x2")

_DISTANCE_OPTIONS = frozenset(
    {"--grid.length", "--grid.attach-length", "--spider.space-radius", "--spider.attach-length"}
)
"""netgenerate options that are distances between junctions or to the network's edge: what a block scale scales."""


def layout(name: str) -> Layout:
    """The layout a name means: one of ``LAYOUTS``, or ``"<layout>*<scale>"``, that layout with its distances
    between junctions and its arms scaled (``"grid3x2*2"``: junctions 240 m apart, arms 180 m; the turn-lane
    section, lanes, speed and signals kept). Real cities' blocks are longer than the layouts': the distance to
    the next junction ahead of a moving vehicle (``rl_prior.data.traffic_stats``, ``junction_distance``) has
    its median at 9 m on the layouts against 16 m on the AV2 sensor logs (BENCHMARKS.md)."""
    base, _, factor = name.partition("*")
    if base not in LAYOUTS:
        raise SumoError(f"unknown SUMO layout {name!r}; known: {sorted(LAYOUTS)}, each also as '<layout>*<scale>'")
    if not factor:
        return LAYOUTS[base]
    try:
        scale = float(factor)
    except ValueError:
        scale = float("nan")
    if not (math.isfinite(scale) and scale > 0):
        raise SumoError(f"SUMO layout {name!r}: the scale after '*' must be a positive number, got {factor!r}")
    lay = LAYOUTS[base]
    args = list(lay.generator)
    for i in range(len(args) - 1):
        if args[i] in _DISTANCE_OPTIONS:
            args[i + 1] = f"{float(args[i + 1]) * scale:g}"
    return replace(lay, name=name, generator=tuple(args))


def layout_file_stem(name: str) -> str:
    """A file or folder name for layout ``name``, without the shell pattern a scaled name's ``*`` would be."""
    return name.replace("*", "-scaled-")


def build_layout(name: str, out_dir: Path, seed: int = 0, sidewalks: bool = False) -> Path:
    """Build layout ``name`` into ``out_dir`` (created); returns the ``.net.xml`` path. With ``sidewalks``
    every road gets one (lane 0, pedestrians only) and every junction crossings (netconvert's guesses), the
    signal programs then rebuilt with their pedestrian phases (same timings for the vehicles' links)."""
    lay = layout(name)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = layout_file_stem(name)
    raw, net = out_dir / f"{stem}.raw.net.xml", out_dir / f"{stem}.net.xml"
    signals = ["--tls.set", ",".join(lay.signals)] if lay.signals else ["--tls.guess"]
    run_tool(
        "netgenerate",
        [
            *lay.generator,
            "-L",
            str(lay.lanes),
            "-S",
            str(lay.speed),
            "--turn-lanes",
            "1",
            "--turn-lanes.length",
            str(lay.turn_lane_m),
            *signals,
            "--tls.left-green.time",
            str(lay.left_green_s),
            "--no-turnarounds",
            "true",
            "--seed",
            str(seed),
            "--no-warnings",
            "-o",
            str(raw),
        ],
        f"layout {name}",
    )
    plain = out_dir / f"{stem}.plain"
    run_tool("netconvert", ["-s", str(raw), "--plain-output-prefix", str(plain), "--no-warnings"], f"layout {name}")
    _add_solid_sections(Path(f"{plain}.edg.xml"), Path(f"{plain}.nod.xml"))
    walking = ["--sidewalks.guess", "--crossings.guess", "--walkingareas"]
    programs = ["--tls.left-green.time", str(lay.left_green_s)] if sidewalks else ["-i", f"{plain}.tll.xml"]
    run_tool(
        "netconvert",
        [
            "-n",
            f"{plain}.nod.xml",
            "-e",
            f"{plain}.edg.xml",
            "-x",
            f"{plain}.con.xml",
            *programs,
            *(walking if sidewalks else []),
            "--no-turnarounds",
            "true",
            "--no-warnings",
            "-o",
            str(net),
        ],
        f"layout {name}",
    )
    return net


def _add_solid_sections(edge_file: Path, node_file: Path) -> None:
    """Solid dividers on each approach's turn-lane section: an edge into a junction (3+ neighbouring nodes)
    from a mid-road node (2 neighbouring nodes, where netgenerate split the road for the turn lane)."""
    edges = ET.parse(edge_file)
    neighbours: dict[str, set[str]] = {}
    for e in edges.getroot().iter("edge"):
        neighbours.setdefault(e.get("from"), set()).add(e.get("to"))
        neighbours.setdefault(e.get("to"), set()).add(e.get("from"))
    for e in edges.getroot().iter("edge"):
        if len(neighbours[e.get("to")]) < 3 or len(neighbours[e.get("from")]) != 2:
            continue
        lanes = {int(lane.get("index")): lane for lane in e.iter("lane")}
        for i in range(int(e.get("numLanes", "1"))):
            lane = lanes.get(i)
            if lane is None:
                lane = ET.SubElement(e, "lane", index=str(i))
            lane.set("changeLeft", SOLID_LINE_CROSSER_CLASS)
            lane.set("changeRight", SOLID_LINE_CROSSER_CLASS)
    edges.write(edge_file)


def import_osm(
    osm_file: Path,
    out_file: Path,
    *,
    signals_guess: bool = True,
    boundary: tuple[float, float, float, float] | None = None,
) -> Path:
    """Turn an OpenStreetMap extract (``.osm`` XML, or gzipped ``.osm.gz``) into a SUMO network with netconvert
    (the user's path to a real road network: pass the result as ``SumoConfig(network_files=(...))``). Keeps
    the roads cars use, with OSM's lane permissions (bus lanes, bicycle lanes and roads closed to bicycles:
    ``--osm.lane-access``, ``--osm.bike-access``) and turn restrictions (connections left out), guesses
    signals where OSM has none, joins the nodes of one junction and removes turnarounds.

    ``boundary`` (lon_min, lat_min, lon_max, lat_max) keeps only the roads inside it: the area the scenarios
    are wanted in, so a city's extract is simulated there alone, its roads cut at the box fed by the
    demand (every road entering the box is an entry road) rather than the whole city simulated."""
    if not Path(osm_file).is_file():
        raise SumoError(f"OSM import: no such file {osm_file}")
    if boundary is not None and not (boundary[0] < boundary[2] and boundary[1] < boundary[3]):
        raise SumoError(f"OSM import: boundary {boundary} is not (lon_min, lat_min, lon_max, lat_max)")
    args = [
        "--osm-files",
        str(osm_file),
        "-o",
        str(out_file),
        "--geometry.remove",
        "--junctions.join",
        "--keep-edges.by-vclass",
        "passenger",
        "--remove-edges.isolated",
        "--no-turnarounds",
        "true",
        "--osm.turn-lanes",
        "--osm.lane-access",
        "--osm.bike-access",
        "--no-warnings",
    ]
    if signals_guess:
        args += ["--tls.guess-signals", "--tls.discard-simple", "--tls.join"]
    if boundary is not None:
        args += ["--keep-edges.in-geo-boundary", ",".join(str(v) for v in boundary)]
    run_tool("netconvert", args, f"OSM file {osm_file}")
    if not Path(out_file).is_file():
        raise SumoError(f"OSM import: netconvert wrote no network for {osm_file} (no drivable roads in it?)")
    return Path(out_file)
