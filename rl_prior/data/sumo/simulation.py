"""One long SUMO run in process (libsumo), recorded at every step: vehicle and pedestrian poses, vehicle
lanes, signal states.

SUMO does the driving: Krauss car following (or the vTypes' model, ``DriverConfig``), the LC2013 lane-change
model with continuous lane changes (``--lanechange.duration``, so a change is a smooth lateral move, not a
jump), its junction model for right of way and red lights. Signal offsets are drawn per seed so junctions are
not in lockstep; ``green_scale`` stretches the green phases.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Callable
from dataclasses import dataclass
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
    it cannot load, a route it cannot drive) raise ``SumoError`` naming the files.

    Vehicles and pedestrians are read with libsumo's getters, one call per value: cheaper than per-vehicle
    subscriptions, which SUMO evaluates into result objects every step and Python converts into dicts. The
    values are the same (SUMO serves both from one function)."""
    ls = _libsumo()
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
        "--time-to-teleport",
        "120",
        "--collision.action",
        "warn",
        "--begin",
        "0",
    ]
    if action_step is not None:
        cmd += ["--default.action-step-length", str(action_step)]
    lane_ids = net.lane_ids
    links = net.signal_ids
    by_tls: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # light -> (link indices, signal ids)
    for (tls, link), sig in links.items():
        by_tls.setdefault(tls, ([], []))
        by_tls[tls][0].append(link)
        by_tls[tls][1].append(sig)
    by_tls = {tls: (np.array(ln), np.array(sg)) for tls, (ln, sg) in by_tls.items()}
    code = {c: SIGNAL_CODE[s] for c, s in SIGNAL_CHARS.items()}
    signal_codes = np.zeros((steps, len(links)), dtype=np.int8)
    live: dict[str, int] = {}  # vehicles in the simulation -> track number, in order of departure
    meta: list[tuple[str, str, int, float]] = []  # per track: vehicle id, type, first recorded step, length
    columns: dict[str, list] = {k: [] for k in _COLUMNS}  # per recorded vehicle-step, in step order
    solid = _solid_sections(net)
    crossers: dict[str, str] = {}  # solid-line crosser -> the last solid-section edge it was sent across
    rng_cross = np.random.default_rng([seed, 5])
    try:
        ls.start(cmd)
    except Exception as err:  # libsumo raises its own TraCIException / FatalTraCIError
        raise SumoError(f"SUMO could not load network {net.network.path} with routes {routes}: {err}") from err
    v = ls.vehicle
    getters = _getters(ls, "vehicle", _COLUMNS[1:])
    person_getters = _getters(ls, "person", ("position", "angle", "speed"))
    walking: dict[str, int] = {}  # pedestrians in the simulation -> track number, in order of departure
    try:
        rng = np.random.default_rng([seed, 3])
        for tls in sorted(by_tls):  # a random point in each light's cycle
            if green_scale != 1.0:  # only then, so the default programs stay SUMO's own, bit for bit
                _scale_greens(ls, tls, green_scale)
            phases = ls.trafficlight.getAllProgramLogics(tls)[0].phases
            k = int(rng.integers(len(phases)))
            ls.trafficlight.setPhase(tls, k)
            ls.trafficlight.setPhaseDuration(tls, float(rng.uniform(0.5, phases[k].duration)))
        states = dict.fromkeys(by_tls, "")
        for step in range(steps):
            ls.simulationStep()
            for vid in ls.simulation.getArrivedIDList():
                del live[vid]
            for vid in ls.simulation.getDepartedIDList():
                vtype = v.getTypeID(vid)
                if "runner" in vtype:
                    v.setSpeedMode(vid, RUNNER_SPEED_MODE)
                if "crosser" in vtype:
                    crossers[vid] = ""
                    # steered across the line at the step it enters a solid section, so it decides every step
                    # (SUMO 1.28 also crashes on close after such a lane change under a longer action step)
                    if action_step is not None:
                        v.setActionStepLength(vid, dt)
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
            for vid in [c for c in crossers if c in live]:
                lane = getters["lane"](vid)
                if lane in solid and crossers[vid] != solid[lane][0]:
                    # into the solid section: change across its divider (SUMO lets this class do it)
                    edge, choices = solid[lane]
                    crossers[vid] = edge
                    v.changeLane(vid, int(choices[int(rng_cross.integers(len(choices)))]), CROSSING_S)
            for tls, (link, sig) in by_tls.items():
                state = ls.trafficlight.getRedYellowGreenState(tls)
                if state != states[tls]:  # held until the light changes again
                    states[tls] = state
                    codes = np.array([code.get(c, 0) for c in state] + [0], dtype=np.int8)
                    signal_codes[step:, sig] = codes[np.minimum(link, len(state))]
    except Exception as err:
        if isinstance(err, SumoError):
            raise
        raise SumoError(f"SUMO failed while simulating {net.network.path} with routes {routes}: {err}") from err
    finally:
        ls.close()
    return Recording(_tracks(meta, columns, lane_ids), signal_codes, steps, dt)


def _scale_greens(ls: ModuleType, tls: str, scale: float) -> None:
    """Stretch the green phases of ``tls``'s program by ``scale`` (yellow and all-red clearance kept)."""
    logic = ls.trafficlight.getAllProgramLogics(tls)[0]
    for phase in logic.phases:
        if "y" not in phase.state.lower() and any(c in "Gg" for c in phase.state):
            phase.duration, phase.minDur, phase.maxDur = (
                x * scale for x in (phase.duration, phase.minDur, phase.maxDur)
            )
    ls.trafficlight.setProgramLogic(tls, logic)


def _tracks(meta: list[tuple[str, str, int, float]], columns: dict[str, list], lane_ids: dict[str, int]) -> list[Track]:
    """The recorded vehicle-steps (in step order) grouped into one ``Track`` per vehicle with any."""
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
        if not len(rows):
            continue
        heading = np.radians(90.0 - angle[rows])
        direction = np.stack([np.cos(heading), np.sin(heading)], axis=1)
        centre = xy[rows] - direction * (length / 2)  # SUMO's position is the front bumper
        heading = (heading + math.pi) % (2 * math.pi) - math.pi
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
