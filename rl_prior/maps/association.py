"""Lane association (paper III-A): an actor's oriented box -> the lane segment(s) it occupies.

A lane is associated when the box overlaps its polygon by at least ``min_overlap`` of the box area and the
lane's direction of travel at the actor is within ``max_heading_diff_deg`` of the actor's heading; during a
lane change the box straddles two lanes and both are returned. Fallback when the box overlaps no compatible
lane (slightly off the mapped lanes, e.g. pulling out of a driveway): the nearest heading-compatible lane
whose polygon lies within ``fallback_radius_m`` of the box. Beyond that the actor is off-map (a parking lot,
an unmapped road) and gets no lanes: its reachable set is empty, so the reachable-lanes reward is zero for it
(Eq. 1 only acts where the ground truth is in reach), and ``LaneAssociation.status`` says so for counting.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
import shapely

from rl_prior.geometry import wrap_angle
from rl_prior.maps.lane_graph import LaneGraph, LaneType


class AssociationStatus(str, Enum):
    OVERLAP = "overlap"  # the box overlaps the returned lanes
    NEAREST = "nearest"  # fallback: the nearest compatible lane within the radius
    OFF_MAP = "off_map"  # no lane: empty reachable set


@dataclass(frozen=True)
class AssociationConfig:
    min_overlap: float = 0.1  # fraction of the box area inside a lane polygon for the lane to count
    max_heading_diff_deg: float = 60.0  # lane direction vs actor heading (lane changes reach ~30 deg)
    fallback_radius_m: float = 2.0  # how far off the lanes the fallback still looks
    lane_types: tuple[LaneType, ...] = (LaneType.VEHICLE, LaneType.BUS)  # lanes a vehicle may occupy


@dataclass(frozen=True)
class LaneAssociation:
    lanes: tuple[int, ...]
    status: AssociationStatus


def oriented_box(position: np.ndarray, heading: float, length: float, width: float) -> np.ndarray:
    """Corners ``[4, 2]`` (world frame) of a box centred at ``position``, ``length`` along ``heading``."""
    c, s = np.cos(heading), np.sin(heading)
    half = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=np.float64) * [length / 2, width / 2]
    return np.asarray(position, dtype=np.float64) + half @ np.array([[c, s], [-s, c]])


def associate_lanes(
    graph: LaneGraph,
    position: np.ndarray,
    heading: float,
    length: float = 4.5,
    width: float = 2.0,
    config: AssociationConfig = AssociationConfig(),
) -> LaneAssociation:
    """The lanes an actor's box occupies (world frame), heading-compatible; see the module docstring."""
    position = np.asarray(position, dtype=np.float64)
    if position.shape != (2,) or not np.isfinite(position).all() or not np.isfinite(heading):
        raise ValueError(f"associate_lanes: position [2] and heading must be finite, got {position}, {heading}")
    if not (length > 0 and width > 0):
        raise ValueError(f"associate_lanes: box size must be positive, got length={length}, width={width}")
    key = (position.tobytes(), float(heading), float(length), float(width), config)
    # kept per box: a stopped actor keeps it over prediction times, and the SDV is also an actor
    return graph.index.remember(
        "association", key, lambda: _associate(graph, position, heading, length, width, config), size=256
    )


def _associate(
    graph: LaneGraph, position: np.ndarray, heading: float, length: float, width: float, config: AssociationConfig
) -> LaneAssociation:
    index = graph.index
    box = shapely.Polygon(oriented_box(position, heading, length, width))
    max_diff = np.deg2rad(config.max_heading_diff_deg)

    def compatible(lane: int) -> bool:
        if graph.segments[lane].lane_type not in config.lane_types:
            return False
        _, _, lane_heading = index.project(lane, position)
        return abs(float(wrap_angle(lane_heading - heading))) <= max_diff

    candidates = index.tree.query(box, predicate="intersects")
    overlap = shapely.area(shapely.intersection(index.tree.geometries[candidates], box))
    overlapping = [
        index.ids[i]
        for i, area in zip(candidates.tolist(), overlap.tolist(), strict=True)
        if area >= config.min_overlap * box.area and compatible(index.ids[i])
    ]
    if overlapping:
        return LaneAssociation(tuple(sorted(overlapping)), AssociationStatus.OVERLAP)
    near = index.tree.query(box, predicate="dwithin", distance=config.fallback_radius_m)
    gap = shapely.distance(index.tree.geometries[near], box)
    near = sorted(zip(gap.tolist(), [index.ids[i] for i in near.tolist()], strict=True))
    for _, lane in near:
        if compatible(lane):
            return LaneAssociation((lane,), AssociationStatus.NEAREST)
    return LaneAssociation((), AssociationStatus.OFF_MAP)
