"""One long SUMO run in process (libsumo), recorded at every step: vehicle and pedestrian poses, vehicle
lanes, signal states.

SUMO does the driving: Krauss car following (or the vTypes' model, ``DriverConfig``), the LC2013 lane-change
model with continuous lane changes (``--lanechange.duration``, so a change is a smooth lateral move, not a
jump), its junction model for right of way and red lights. Signal offsets are drawn per seed so junctions are
not in lockstep; ``green_scale`` stretches the green phases.

A vehicle SUMO cannot insert (its class may not depart on any lane of its first road, a route it cannot
drive) is dropped by SUMO (``--ignore-route-errors``) and counted, never a failed simulation: the recording's
``counts`` hold the vehicles dropped, those still waiting to enter at the end (a full entry road) and SUMO's
teleports (a vehicle stuck for ``--time-to-teleport``, moved on).
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from itertools import chain, repeat
from pathlib import Path
from types import ModuleType

import numpy as np

from rl_prior.data.scenario import SIGNAL_CODE
from rl_prior.data.sumo.demand import PEDESTRIAN
from rl_prior.data.sumo.lanegraph import SIGNAL_CHARS, NetworkGraph
from rl_prior.data.sumo.networks import SOLID_LINE_CROSSER_CLASS
from rl_prior.data.sumo.tools import SumoError, SumoNotInstalledError

LANE_CHANGE_S = 2.0  # duration of a lane change
# SUMO speed mode of a red-light runner: safe speed, max accel and decel kept; right of way and red lights
# disregarded (bits 3 and 4 cleared)
RUNNER_SPEED_MODE = 0b00111
CROSSING_S = 3.0  # how long a solid-line crosser holds the lane it changed into before the stop line
LIVE: list = []  # the open ``live.LiveSimulation`` (libsumo holds one simulation per process)


@dataclass
class Track:
    """One vehicle's or pedestrian's recording from its first step: box centre, heading, speed, lane (graph id,
    -1 none: always for a pedestrian), position along the lane (m)."""

    vehicle_id: str
    vtype: str
    start: int
    xy: np.ndarray  # [n, 2]
    heading: np.ndarray  # [n]
    speed: np.ndarray  # [n]
    lane: np.ndarray  # [n] int64
    lane_pos: np.ndarray  # [n]

    @property
    def end(self) -> int:
        return self.start + len(self.heading)


@dataclass
class Recording:
    tracks: list[Track]  # in order of first appearance
    signal_codes: np.ndarray  # [steps, num_signals] int8 codes of ``SIGNAL_CODES``
    steps: int
    dt: float
    # vehicles SUMO dropped (could not insert), still waiting to enter at the end, teleported; see the module
    counts: dict[str, int] = field(default_factory=dict)


def _libsumo() -> ModuleType:
    try:
        # libsumo prints a warning on import when pyarrow's version differs from the one it was built with; it
        # only matters for SUMO's parquet output, which is not used here
        with contextlib.redirect_stdout(io.StringIO()):
            import libsumo
    except ImportError as err:
        raise SumoNotInstalledError("libsumo is not installed: `pip install libsumo`") from err
    return libsumo


def _solid_sections(net: NetworkGraph) -> dict[str, tuple[str, list[int]]]:
    """SUMO lane id -> (its edge, the lane indices a crosser may change to) for lanes with a solid divider."""
    out = {}
    for _, _, lanes in net.network.edges.values():
        drives = [net.network.lanes[lid].permits(SOLID_LINE_CROSSER_CLASS) for lid in lanes]  # not a sidewalk
        for i, lid in enumerate(lanes):
            lane = net.network.lanes[lid]
            targets = []
            if i + 1 < len(lanes) and lane.change_left is not None and "passenger" not in lane.change_left:
                targets.append(i + 1)
            if i > 0 and lane.change_right is not None and "passenger" not in lane.change_right:
                targets.append(i - 1)
            targets = [k for k in targets if drives[k]]
            if targets:
                out[lid] = (lane.edge, targets)
    return out


def sumo_command(net: NetworkGraph, routes: Path, seed: int, dt: float, action_step: float | None) -> list[str]:
    """The ``sumo`` command line of a simulation of ``net`` with the demand in ``routes``."""
    cmd = [
        "sumo",
        "-n",
        str(net.network.path),
        "-r",
        str(routes),
        "--step-length",
        str(dt),
        "--seed",
        str(seed),
        "--lanechange.duration",
        str(LANE_CHANGE_S),
        "--no-step-log",
        "true",
        "--no-warnings",
        "true",
        "--ignore-route-errors",
        "true",
        "--time-to-teleport",
        "120",
        "--collision.action",
        "warn",
        "--begin",
        "0",
    ]
    if action_step is not None:
        cmd += ["--default.action-step-length", str(action_step)]
    return cmd


def lights_by_tls(net: NetworkGraph) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Traffic light id -> (its link indices, the lane graph's signal id of each)."""
    by_tls: dict[str, tuple[list[int], list[int]]] = {}
    for (tls, link), sig in net.signal_ids.items():
        by_tls.setdefault(tls, ([], []))
        by_tls[tls][0].append(link)
        by_tls[tls][1].append(sig)
    return {tls: (np.array(ln), np.array(sg)) for tls, (ln, sg) in by_tls.items()}


class TrafficControl:
    """What the library adds to SUMO's own drivers, the same in the recording and in a live (closed-loop)
    simulation: the green phases stretched by ``green_scale`` and a random point in each light's cycle at the
    start, the red-light runners' speed mode, and the
    solid-line crossers steered across the divider of each solid section they enter. Its state (which
    section each crosser was last sent across, the crossing draws) is plain Python: a copy of it saved beside
    a SUMO state (``copy.deepcopy``) continues it."""

    def __init__(
        self, net: NetworkGraph, seed: int, dt: float, action_step: float | None, green_scale: float = 1.0
    ) -> None:
        self.seed, self.dt, self.action_step, self.green_scale = seed, dt, action_step, green_scale
        self.solid = _solid_sections(net)
        self.crossers: dict[str, str] = {}  # solid-line crosser -> the last solid-section edge it was sent across
        self.rng_cross = np.random.default_rng([seed, 5])

    def start(self, ls: ModuleType, by_tls: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
        """Each light at a random point of its cycle (before the first step), its greens stretched."""
        rng = np.random.default_rng([self.seed, 3])
        for tls in sorted(by_tls):
            if self.green_scale != 1.0:  # only then, so the default programs stay SUMO's own, bit for bit
                _scale_greens(ls, tls, self.green_scale)
            phases = ls.trafficlight.getAllProgramLogics(tls)[0].phases
            k = int(rng.integers(len(phases)))
            ls.trafficlight.setPhase(tls, k)
            ls.trafficlight.setPhaseDuration(tls, float(rng.uniform(0.5, phases[k].duration)))

    def departed(self, ls: ModuleType, vid: str, vtype: str) -> None:
        """A vehicle that entered the simulation this step: a violator gets its behaviour."""
        if "runner" in vtype:
            ls.vehicle.setSpeedMode(vid, RUNNER_SPEED_MODE)
        if "crosser" in vtype:
            self.crossers[vid] = ""
            # steered across the line at the step it enters a solid section, so it decides every step
            # (SUMO 1.28 also crashes on close after such a lane change under a longer action step)
            if self.action_step is not None:
                ls.vehicle.setActionStepLength(vid, self.dt)

    def steer(self, ls: ModuleType, live: Collection[str], lane_of: Callable[[str], str]) -> None:
        """After a step: every crosser in ``live`` that entered a solid section changes across its divider
        (SUMO lets this class do it)."""
        for vid in [c for c in self.crossers if c in live]:
            lane = lane_of(vid)
            if lane in self.solid and self.crossers[vid] != self.solid[lane][0]:
                edge, choices = self.solid[lane]
                self.crossers[vid] = edge
                ls.vehicle.changeLane(vid, int(choices[int(self.rng_cross.integers(len(choices)))]), CROSSING_S)


def signal_codes_of(ls: ModuleType, tls: str, link: np.ndarray) -> np.ndarray:
    """The ``SIGNAL_CODES`` codes of light ``tls``'s links ``link`` now (0, unknown, past its state string)."""
    state = ls.trafficlight.getRedYellowGreenState(tls)
    codes = np.array([_CODE.get(c, 0) for c in state] + [0], dtype=np.int8)
    return codes[np.minimum(link, len(state))]


_CODE = {c: SIGNAL_CODE[s] for c, s in SIGNAL_CHARS.items()}


def run_simulation(
    net: NetworkGraph,
    routes: Path,
    seed: int,
    steps: int,
    dt: float,
    record_from: int = 0,
    action_step: float | None = None,
    green_scale: float = 1.0,
) -> Recording:
    """Simulate ``steps`` steps of ``dt`` on ``net`` with the demand in ``routes``, recording every vehicle and
    pedestrian from step ``record_from`` on (the warm-up before it is simulated, not recorded); drivers decide
    (car following, lane changes) every ``action_step`` seconds (None: every step); every signal's green
    phases (those without yellow) last ``green_scale`` times the network's. SUMO's errors (a network
    it cannot load) raise ``SumoError`` naming the files; a vehicle it cannot insert is dropped and counted.

    Vehicles and pedestrians are read with libsumo's getters, one call per value: cheaper than per-vehicle
    subscriptions, which SUMO evaluates into result objects every step and Python converts into dicts. The
    values are the same (SUMO serves both from one function)."""
    if LIVE:
        raise SumoError("run_simulation: a live SUMO simulation is open in this process (libsumo runs one at a time)")
    ls = _libsumo()
    cmd = sumo_command(net, routes, seed, dt, action_step)
    lane_ids = net.lane_ids
    by_tls = lights_by_tls(net)
    signal_codes = np.zeros((steps, len(net.signal_ids)), dtype=np.int8)
    live: dict[str, int] = {}  # vehicles in the simulation -> track number, in order of departure
    meta: list[tuple[str, str, int, float]] = []  # per track: vehicle id, type, first recorded step, length
    columns: dict[str, list] = {k: [] for k in _COLUMNS}  # per recorded vehicle-step, in step order
    control = TrafficControl(net, seed, dt, action_step, green_scale)
    try:
        ls.start(cmd)
    except Exception as err:  # libsumo raises its own TraCIException / FatalTraCIError
        raise SumoError(f"SUMO could not load network {net.network.path} with routes {routes}: {err}") from err
    v = ls.vehicle
    getters = _getters(ls, "vehicle", _COLUMNS[1:])
    person_getters = _getters(ls, "person", ("position", "angle", "speed"))
    walking: dict[str, int] = {}  # pedestrians in the simulation -> track number, in order of departure
    departed: set[str] = set()
    teleports = 0
    try:
        loaded = set(ls.simulation.getLoadedIDList())  # those loaded at the start
        control.start(ls, by_tls)
        states = dict.fromkeys(by_tls, "")
        for step in range(steps):
            ls.simulationStep()
            loaded.update(ls.simulation.getLoadedIDList())
            teleports += ls.simulation.getStartingTeleportNumber()
            for vid in ls.simulation.getArrivedIDList():
                del live[vid]
            for vid in ls.simulation.getDepartedIDList():
                departed.add(vid)
                vtype = v.getTypeID(vid)
                control.departed(ls, vid, vtype)
                live[vid] = len(meta)
                meta.append((vid, vtype, max(step, record_from), v.getLength(vid)))
            for pid in ls.simulation.getArrivedPersonIDList():
                del walking[pid]
            for pid in ls.simulation.getDepartedPersonIDList():
                walking[pid] = len(meta)
                meta.append((pid, PEDESTRIAN, max(step, record_from), ls.person.getLength(pid)))
            if step >= record_from:
                ids = list(live)
                columns["track"] += live.values()
                for name, get in getters.items():
                    columns[name] += map(get, ids)
                if walking:  # on no lane of the lane graph: lane "" (-1), position 0
                    ids = list(walking)
                    columns["track"] += walking.values()
                    for name, get in person_getters.items():
                        columns[name] += map(get, ids)
                    columns["lane"] += [""] * len(ids)
                    columns["lane_position"] += [0.0] * len(ids)
            control.steer(ls, live, getters["lane"])
            for tls, (link, sig) in by_tls.items():
                state = ls.trafficlight.getRedYellowGreenState(tls)
                if state != states[tls]:  # held until the light changes again
                    states[tls] = state
                    signal_codes[step:, sig] = signal_codes_of(ls, tls, link)
        waiting = set(ls.simulation.getPendingVehicles())
        # loaded, never in the network and not waiting: discarded by SUMO, or loaded ahead of a departure time
        # past the end (SUMO still knows those)
        dropped = sum(not _known(v, vid) for vid in loaded - departed - waiting)
    except Exception as err:
        if isinstance(err, SumoError):
            raise
        raise SumoError(f"SUMO failed while simulating {net.network.path} with routes {routes}: {err}") from err
    finally:
        ls.close()
    counts = {
        "vehicles_dropped": dropped,
        "vehicles_not_inserted_at_end": len(waiting),
        "vehicles_teleported": teleports,
    }
    return Recording(_tracks(meta, columns, lane_ids), signal_codes, steps, dt, counts)


def _known(vehicles: ModuleType, vid: str) -> bool:
    """Whether SUMO still holds vehicle ``vid`` (libsumo raises on one it discarded)."""
    try:
        vehicles.getTypeID(vid)
    except Exception:  # libsumo's TraCIException
        return False
    return True


def _scale_greens(ls: ModuleType, tls: str, scale: float) -> None:
    """Stretch the green phases of ``tls``'s program by ``scale`` (yellow and all-red clearance kept)."""
    logic = ls.trafficlight.getAllProgramLogics(tls)[0]
    for phase in logic.phases:
        if "y" not in phase.state.lower() and any(c in "Gg" for c in phase.state):
            phase.duration, phase.minDur, phase.maxDur = (
                x * scale for x in (phase.duration, phase.minDur, phase.maxDur)
            )
    ls.trafficlight.setProgramLogic(tls, logic)


def box_pose(front: np.ndarray, angle_deg: np.ndarray, length: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Box centres ``[n, 2]`` and headings ``[n]`` (rad, x-axis based, in ``[-pi, pi)``) from SUMO's poses:
    its position is the front bumper, its angle in degrees clockwise from north; ``length`` per row or one."""
    heading = np.radians(90.0 - angle_deg)
    direction = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    centre = front - direction * (np.asarray(length, dtype=np.float64)[..., None] / 2)
    return centre, (heading + math.pi) % (2 * math.pi) - math.pi


# libsumo answers INVALID_DOUBLE_VALUE (-2^30) for a vehicle off the road (teleporting after a jam): beyond
# these bounds a recorded value is not a state
_MAX_COORDINATE_M = 1.0e7
_MAX_SPEED_MPS = 1.0e3


def _tracks(meta: list[tuple[str, str, int, float]], columns: dict[str, list], lane_ids: dict[str, int]) -> list[Track]:
    """The recorded vehicle-steps (in step order) grouped into one ``Track`` per vehicle with any. A track ends
    at its first step without a state (a teleport: the vehicle jumps elsewhere, so what follows is not its
    motion); the steps from there on are left out."""
    if not columns["track"]:
        return []
    n = len(columns["track"])
    track = np.fromiter(columns["track"], np.int64, n)
    xy = np.fromiter(chain.from_iterable(columns["position"]), np.float64, 2 * n).reshape(n, 2)
    angle, speed, lane_pos = (np.fromiter(columns[k], np.float64, n) for k in ("angle", "speed", "lane_position"))
    lane = np.fromiter(map(lane_ids.get, columns["lane"], repeat(-1)), np.int64, n)
    order = np.argsort(track, kind="stable")  # per track, in step order
    bounds = np.concatenate([[0], np.cumsum(np.bincount(track, minlength=len(meta)))])
    tracks = []
    for k, (vid, vtype, start, length) in enumerate(meta):
        rows = order[bounds[k] : bounds[k + 1]]
        state = (np.abs(xy[rows]) < _MAX_COORDINATE_M).all(axis=1) & (np.abs(speed[rows]) < _MAX_SPEED_MPS)
        if not state.all():  # cut at the first step without a state; leading ones move the start
            first = int(np.argmax(state))
            last = first + (int(np.argmin(state[first:])) if not state[first:].all() else len(rows) - first)
            rows, start = rows[first:last], start + first
        if not len(rows):
            continue
        centre, heading = box_pose(xy[rows], angle[rows], length)
        tracks.append(Track(vid, vtype, start, centre, heading, speed[rows], lane[rows], lane_pos[rows]))
    return tracks


_COLUMNS = ("track", "position", "angle", "speed", "lane", "lane_position")


def _getters(ls: ModuleType, domain: str, columns: tuple[str, ...]) -> dict[str, Callable]:
    """The getters of ``columns`` (of ``_COLUMNS``) in libsumo's ``domain`` (vehicle, person): libsumo's
    compiled functions where its build exposes them (a Python frame less per call, ~10^6 calls per
    simulation), else its wrappers."""
    flat = getattr(ls, "_libsumo", None)
    names = {
        "position": "getPosition",
        "angle": "getAngle",
        "speed": "getSpeed",
        "lane": "getLaneID",
        "lane_position": "getLanePosition",
    }
    return {k: getattr(flat, f"{domain}_{names[k]}", None) or getattr(getattr(ls, domain), names[k]) for k in columns}
