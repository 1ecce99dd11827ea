"""A SUMO ``.net.xml`` read into what the lane graph and the demand need: lanes, connections, signal links.

SUMO's vocabulary: an *edge* is a road section in one direction holding *lanes* (index 0 the rightmost, a
sidewalk where there is one); *internal* edges (ids starting with ``:``) are the paths across a junction,
*crossings* and *walking areas* the pedestrians' (read only as crosswalk shapes); a *connection* joins a lane to a
lane of the next edge, ``via`` the first internal lane of its path, with a direction (``s``traight,
``l``eft, ``r``ight, ``t``urnaround, ``L``/``R`` partial) and, at a signalised junction, the traffic light
``tl`` and the ``linkIndex`` of its signal in that light's state string.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rl_prior.data.sumo.tools import SumoError


@dataclass(frozen=True)
class SumoLane:
    id: str
    edge: str
    index: int
    shape: np.ndarray  # [N, 2] along the direction of travel
    width: float
    internal: bool
    change_left: frozenset[str] | None  # vehicle classes that may change left; None: every class
    change_right: frozenset[str] | None
    allow: frozenset[str] | None  # classes allowed on the lane; None: every class but ``disallow``
    disallow: frozenset[str] = frozenset()

    def permits(self, vclass: str) -> bool:
        return vclass not in self.disallow and (self.allow is None or vclass in self.allow)


@dataclass(frozen=True)
class Connection:
    from_lane: str
    to_lane: str
    via: str | None
    direction: str
    tl: str | None
    link_index: int | None


@dataclass
class SumoNetwork:
    path: Path
    lanes: dict[str, SumoLane]
    edges: dict[str, tuple[str, str, tuple[str, ...]]]  # normal edges: (from node, to node, lanes right->left)
    connections: list[Connection] = field(default_factory=list)
    node_types: dict[str, str] = field(default_factory=dict)
    crossings: list[tuple[np.ndarray, float]] = field(default_factory=list)  # pedestrian crossings: shape, width

    def successors(self) -> dict[str, list[str]]:
        """Lane -> the lanes entered next: a connection's first internal lane (or its target lane directly)."""
        out: dict[str, list[str]] = {lane: [] for lane in self.lanes}
        for c in self.connections:
            nxt = c.via or c.to_lane
            if c.from_lane in out and nxt in self.lanes and nxt not in out[c.from_lane]:
                out[c.from_lane].append(nxt)
        return out

    def signal_links(self) -> dict[tuple[str, int], str]:
        """``(traffic light, link index)`` -> the lane it governs entry into (the connection's first lane)."""
        return {
            (c.tl, c.link_index): c.via or c.to_lane
            for c in self.connections
            if c.tl is not None and c.link_index is not None and not c.from_lane.startswith(":")
        }


def _classes(value: str | None) -> frozenset[str] | None:
    return None if value is None else frozenset(value.split())


def _shape(text: str) -> np.ndarray:
    return np.array([[float(v) for v in p.split(",")[:2]] for p in text.split()], dtype=np.float64)


def read_network(path: str | Path) -> SumoNetwork:
    """Parse a SUMO network file; a missing, unparsable or lane-less file raises ``SumoError``."""
    path = Path(path)
    if not path.is_file():
        raise SumoError(f"SUMO network {path}: no such file")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise SumoError(f"SUMO network {path}: not valid XML ({err})") from err
    if root.tag != "net":
        raise SumoError(f"SUMO network {path}: root element is <{root.tag}>, expected <net>")
    lanes: dict[str, SumoLane] = {}
    edges: dict[str, tuple[str, str, tuple[str, ...]]] = {}
    crossings = []
    for e in root.iter("edge"):
        internal = e.get("function") == "internal"
        if e.get("function") == "crossing":
            crossings += [(_shape(ln.get("shape")), float(ln.get("width", "4.0"))) for ln in e.iter("lane")]
        if e.get("function") not in (None, "normal", "internal"):
            continue  # crossings, walking areas
        ids = []
        for ln in e.iter("lane"):
            lane = SumoLane(
                id=ln.get("id"),
                edge=e.get("id"),
                index=int(ln.get("index")),
                shape=_shape(ln.get("shape")),
                width=float(ln.get("width", "3.2")),
                internal=internal,
                change_left=_classes(ln.get("changeLeft")),
                change_right=_classes(ln.get("changeRight")),
                allow=_classes(ln.get("allow")),
                disallow=_classes(ln.get("disallow")) or frozenset(),
            )
            lanes[lane.id] = lane
            ids.append(lane.id)
        if not internal:
            edges[e.get("id")] = (e.get("from"), e.get("to"), tuple(ids))
    if not edges:
        raise SumoError(f"SUMO network {path}: no roads in it")
    connections = []
    for c in root.iter("connection"):
        tl, link = c.get("tl"), c.get("linkIndex")
        from_lane, to_lane = f"{c.get('from')}_{c.get('fromLane')}", f"{c.get('to')}_{c.get('toLane')}"
        if from_lane not in lanes or to_lane not in lanes:
            continue  # onto or off a crossing or walking area: pedestrians only
        connections.append(
            Connection(
                from_lane=from_lane,
                to_lane=to_lane,
                via=c.get("via"),
                direction=c.get("dir", "s"),
                tl=tl,
                link_index=None if link is None else int(link),
            )
        )
    nodes = {j.get("id"): j.get("type") for j in root.iter("junction") if j.get("type") != "internal"}
    return SumoNetwork(path, lanes, edges, connections, nodes, crossings)
