"""The one scenario format every source converts to.

A ``Scenario`` is plain arrays over ``A`` actors and ``T`` timesteps a fixed ``dt`` apart, world (city) frame,
metres and radians. A value of a track is only meaningful where ``valid`` is True (elsewhere it is 0, never
NaN). Signal states are arrays of codes over time, one per ``TrafficSignal`` id of the lane graph.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from rl_prior.maps.lane_graph import LaneGraph, SignalState


class DataFormatError(ValueError):
    """A data file is missing, truncated or inconsistent; the message names the file and the problem."""


class ActorType(IntEnum):
    VEHICLE = 0
    BUS = 1
    MOTORCYCLIST = 2
    CYCLIST = 3
    PEDESTRIAN = 4
    STATIC = 5
    UNKNOWN = 6


# Types whose motion the predictor is trained on (the paper predicts vehicles).
VEHICLE_TYPES: frozenset[ActorType] = frozenset({ActorType.VEHICLE, ActorType.BUS, ActorType.MOTORCYCLIST})

# Box (length, width) in metres for sources that do not log sizes (AV2 motion forecasting): typical values.
DEFAULT_BOX_SIZE: dict[ActorType, tuple[float, float]] = {
    ActorType.VEHICLE: (4.5, 2.0),
    ActorType.BUS: (12.0, 2.6),
    ActorType.MOTORCYCLIST: (2.2, 0.8),
    ActorType.CYCLIST: (1.8, 0.7),
    ActorType.PEDESTRIAN: (0.7, 0.7),
    ActorType.STATIC: (1.0, 1.0),
    ActorType.UNKNOWN: (1.0, 1.0),
}

# Labelled rule violations: crossing a stop line on red, changing lane across a solid line.
VIOLATION_KINDS: tuple[str, ...] = ("red_light", "solid_line")

# Signal states are stored as int8 codes: the index in this tuple.
SIGNAL_CODES: tuple[SignalState, ...] = (
    SignalState.UNKNOWN,
    SignalState.GREEN,
    SignalState.YELLOW,
    SignalState.RED,
)
SIGNAL_CODE: dict[SignalState, int] = {s: i for i, s in enumerate(SIGNAL_CODES)}


@dataclass
class Scenario:
    """Actor tracks, the SDV, the lane graph, signal states over time, and provenance.

    Attributes:
        scenario_id: the source's id of the scenario (log id for sensor logs, seed-derived for the simulator).
        source: ``"av2_forecasting"``, ``"av2_sensor"``, ``"womd"`` or ``"sumo"``.
        city: the city (or simulator layout) name.
        dt: seconds between timesteps.
        track_ids: ``[A]`` the source's track ids.
        actor_types: ``[A]`` int8 ``ActorType``.
        positions: ``[A, T, 2]`` float64 world frame.
        headings: ``[A, T]`` float64 radians, world frame.
        velocities: ``[A, T, 2]`` float64 m/s, world frame.
        box_sizes: ``[A, 2]`` float64 (length, width), metres.
        valid: ``[A, T]`` bool.
        sdv_index: row of the self-driving vehicle.
        lane_graph: the map, with marking types and traffic signals.
        signal_states: signal id -> ``[T]`` int8 codes of ``SIGNAL_CODES``; empty when the source has none.
        observed_steps: steps ``0..observed_steps-1`` are the past a predictor may see; ``T`` when no split.
        split: ``"train"``, ``"val"``, ``"test"`` or ``""``; ``"test"`` means no future is logged.
        focal_index: the source's focal track (AV2 forecasting), else None.
        sdv_route: lane ids of the SDV's planned route where the source has a planner (the simulator), else
            None (the route is then derived from the SDV's logged future).
        path: the file or directory it was read from ("" for the simulator).
        track_labels: per-track labels ``[A]`` a simulator knows and real logs do not, e.g. the SUMO source's
            ``"red_light_runner"`` / ``"solid_line_crosser"`` (the vehicle's disposition); empty for AV2; WOMD's
            ``"tracks_to_predict"`` / ``"objects_of_interest"`` (bool).
        violations: rule violations the source labels (the simulator): kind (``VIOLATION_KINDS``) ->
            ``[A, T]`` bool, True at the step a track commits one; empty when the source has no labels.
    """

    scenario_id: str
    source: str
    city: str
    dt: float
    track_ids: list[str]
    actor_types: np.ndarray
    positions: np.ndarray
    headings: np.ndarray
    velocities: np.ndarray
    box_sizes: np.ndarray
    valid: np.ndarray
    sdv_index: int
    lane_graph: LaneGraph
    signal_states: dict[int, np.ndarray] = field(default_factory=dict)
    observed_steps: int | None = None
    split: str = ""
    focal_index: int | None = None
    sdv_route: tuple[int, ...] | None = None
    path: str = ""
    track_labels: dict[str, np.ndarray] = field(default_factory=dict)
    violations: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        where = f"scenario {self.source}/{self.scenario_id}"
        a, t = self.valid.shape if self.valid.ndim == 2 else (-1, -1)
        expect = {
            "valid": (self.valid, (a, t)),
            "positions": (self.positions, (a, t, 2)),
            "headings": (self.headings, (a, t)),
            "velocities": (self.velocities, (a, t, 2)),
            "box_sizes": (self.box_sizes, (a, 2)),
            "actor_types": (self.actor_types, (a,)),
        }
        for name, (arr, shape) in expect.items():
            if arr.shape != shape:
                raise DataFormatError(f"{where}: {name} has shape {arr.shape}, expected {shape}")
        if len(self.track_ids) != a:
            raise DataFormatError(f"{where}: {len(self.track_ids)} track ids for {a} tracks")
        if not 0 <= self.sdv_index < a:
            raise DataFormatError(f"{where}: SDV index {self.sdv_index} out of range for {a} tracks")
        if not self.dt > 0:
            raise DataFormatError(f"{where}: dt must be positive, got {self.dt}")
        for name in ("positions", "headings", "velocities"):
            arr = getattr(self, name)
            if not np.isfinite(arr).all():
                raise DataFormatError(f"{where}: non-finite {name}")
        for sig_id, states in self.signal_states.items():
            if sig_id not in self.lane_graph.signals:
                raise DataFormatError(f"{where}: signal states for unknown signal {sig_id}")
            if states.shape != (t,):
                raise DataFormatError(f"{where}: signal {sig_id} states have shape {states.shape}, expected ({t},)")
        for name, labels in self.track_labels.items():
            if labels.shape != (a,):
                raise DataFormatError(f"{where}: track label {name!r} has shape {labels.shape}, expected ({a},)")
        for kind, steps in self.violations.items():
            if kind not in VIOLATION_KINDS:
                raise DataFormatError(f"{where}: unknown violation kind {kind!r}; known: {VIOLATION_KINDS}")
            if steps.shape != (a, t) or steps.dtype != np.bool_:
                raise DataFormatError(f"{where}: violations[{kind!r}] must be bool ({a}, {t}), got {steps.shape}")
        if self.observed_steps is None:
            self.observed_steps = t
        if not 0 < self.observed_steps <= t:
            raise DataFormatError(f"{where}: observed_steps {self.observed_steps} not in 1..{t}")

    @property
    def num_tracks(self) -> int:
        return self.valid.shape[0]

    @property
    def num_steps(self) -> int:
        return self.valid.shape[1]

    @property
    def has_future(self) -> bool:
        """Whether a future is logged: anything after the observed steps (False on the AV2 test split); a
        source without a past/future split (``observed_steps == T``) logs its whole span."""
        if self.observed_steps == self.num_steps:
            return self.split != "test"
        return bool(self.valid[:, self.observed_steps :].any())

    def signal_states_at(self, step: int) -> dict[int, SignalState]:
        """Signal id -> state at ``step``, the form ``LaneGraph.governing_state`` takes."""
        return {sig: SIGNAL_CODES[int(codes[step])] for sig, codes in self.signal_states.items()}


def signal_codes(states: Mapping[int, list[SignalState]]) -> dict[int, np.ndarray]:
    """Signal id -> list of states over time, as the int8 code arrays a ``Scenario`` stores."""
    return {sig: np.array([SIGNAL_CODE[s] for s in seq], dtype=np.int8) for sig, seq in states.items()}
