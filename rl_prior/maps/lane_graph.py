"""The lane-graph data model: plain data, world (city) frame, metres.

Nodes are lane segments; edges are successor / predecessor (along the direction of travel) and left / right
neighbour (a lane change). Traffic signals say which lanes they govern; their states live with the scenario
(they change over time) and are passed in at the time of prediction.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from functools import cached_property

import numpy as np

from rl_prior.maps.lane_index import LaneIndex


class LaneType(str, Enum):
    VEHICLE = "VEHICLE"
    BIKE = "BIKE"
    BUS = "BUS"


class MarkType(str, Enum):
    """Lane-divider marking types, spelled as in Argoverse 2.

    Mixed markings ``DASH_SOLID_*`` / ``SOLID_DASH_*`` name the two lines from the inside out, as seen by the
    lane that owns the boundary: ``DASH_SOLID`` = the dashed line is next to the owning lane, the solid line
    next to the neighbour (av2-api ``av2/rendering/map.py``, ``render_lane_boundary_egoview``). Which side may
    cross is decided in ``rl_prior.maps.rules``.
    """

    NONE = "NONE"
    UNKNOWN = "UNKNOWN"
    SOLID_WHITE = "SOLID_WHITE"
    SOLID_YELLOW = "SOLID_YELLOW"
    SOLID_BLUE = "SOLID_BLUE"
    DASHED_WHITE = "DASHED_WHITE"
    DASHED_YELLOW = "DASHED_YELLOW"
    DOUBLE_SOLID_WHITE = "DOUBLE_SOLID_WHITE"
    DOUBLE_SOLID_YELLOW = "DOUBLE_SOLID_YELLOW"
    DOUBLE_DASH_WHITE = "DOUBLE_DASH_WHITE"
    DOUBLE_DASH_YELLOW = "DOUBLE_DASH_YELLOW"
    DASH_SOLID_WHITE = "DASH_SOLID_WHITE"
    DASH_SOLID_YELLOW = "DASH_SOLID_YELLOW"
    SOLID_DASH_WHITE = "SOLID_DASH_WHITE"
    SOLID_DASH_YELLOW = "SOLID_DASH_YELLOW"

    @classmethod
    def parse(cls, value: str | None) -> MarkType:
        """Normalise a marking name from real data (case, spaces, hyphens; ``None`` -> ``NONE``)."""
        if value is None:
            return cls.NONE
        name = str(value).strip().upper().replace("-", "_").replace(" ", "_")
        try:
            return cls(name)
        except ValueError as err:
            raise ValueError(f"unknown lane marking type {value!r}; known: {[m.value for m in cls]}") from err


class SignalState(str, Enum):
    GREEN = "GREEN"
    YELLOW = "YELLOW"
    RED = "RED"
    UNKNOWN = "UNKNOWN"


@dataclass(frozen=True)
class LaneSegment:
    """One lane segment. Polylines: ``[N, 2]`` float64, world frame, ordered along the direction of travel."""

    id: int
    centerline: np.ndarray
    left_boundary: np.ndarray
    right_boundary: np.ndarray
    lane_type: LaneType = LaneType.VEHICLE
    is_intersection: bool = False
    left_mark: MarkType = MarkType.NONE
    right_mark: MarkType = MarkType.NONE
    successors: tuple[int, ...] = ()
    predecessors: tuple[int, ...] = ()
    left_neighbor: int | None = None
    right_neighbor: int | None = None

    @property
    def polygon(self) -> np.ndarray:
        """The lane surface ``[P, 2]``: the left boundary, then the right boundary walked backwards."""
        return np.concatenate([self.left_boundary, self.right_boundary[::-1]], axis=0)

    @property
    def length(self) -> float:
        """Arc length of the centerline, metres."""
        return float(np.linalg.norm(np.diff(self.centerline, axis=0), axis=-1).sum())


@dataclass(frozen=True)
class TrafficSignal:
    """A signal head: entering any lane in ``governed_lanes`` is what a red light forbids."""

    id: int
    governed_lanes: tuple[int, ...]


@dataclass(frozen=True)
class StopSign:
    """A stop sign at ``position [2]`` controlling ``lanes`` (WOMD maps them; kept, no rule reads them yet)."""

    position: np.ndarray
    lanes: tuple[int, ...]


@dataclass
class LaneGraph:
    """Lane segments by id, traffic signals and the other map layers (polygons ``[P, 2]``, polylines
    ``[N, 2]``, world frame); ``road_edges`` (curbs, medians) and ``stop_signs`` where the source maps them."""

    segments: dict[int, LaneSegment]
    signals: dict[int, TrafficSignal] = field(default_factory=dict)
    crosswalks: list[np.ndarray] = field(default_factory=list)
    drivable_areas: list[np.ndarray] = field(default_factory=list)
    road_edges: list[np.ndarray] = field(default_factory=list)
    stop_signs: list[StopSign] = field(default_factory=list)

    def __post_init__(self) -> None:
        for seg_id, seg in self.segments.items():
            if seg_id != seg.id:
                raise ValueError(f"LaneGraph: segment stored under id {seg_id} has id {seg.id}")
        for sig in self.signals.values():
            missing = [lane for lane in sig.governed_lanes if lane not in self.segments]
            if missing:
                raise ValueError(f"LaneGraph: signal {sig.id} governs unknown lane ids {missing}")

    @cached_property
    def index(self) -> LaneIndex:
        """Lane polygons, STRtree, centerline projections: built on first use (the graph is then frozen)."""
        return LaneIndex(self)

    def vehicle_segments(self) -> list[LaneSegment]:
        return [s for s in self.segments.values() if s.lane_type is LaneType.VEHICLE]

    def governing_state(self, signal_states: Mapping[int, SignalState]) -> dict[int, SignalState]:
        """Lane id -> state of the signal governing it, for lanes that have one (``UNKNOWN``: no state)."""
        out: dict[int, SignalState] = {}
        for sig in self.signals.values():
            state = signal_states.get(sig.id, SignalState.UNKNOWN)
            for lane in sig.governed_lanes:
                out[lane] = state
        return out
