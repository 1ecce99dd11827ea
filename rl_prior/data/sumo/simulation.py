"""One long SUMO run in process (libsumo), recorded at every step: vehicle poses, lanes and signal states.

SUMO does the driving: Krauss car following, the LC2013 lane-change model with continuous lane changes
(``--lanechange.duration``, so a change is a smooth lateral move, not a jump), its junction model for right of
way and red lights. Signal offsets are drawn per seed so junctions are not in lockstep.
"""

from __future__ import annotations

import contextlib
import io
import math
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np

from rl_prior.data.scenario import SIGNAL_CODE
from rl_prior.data.sumo.lanegraph import SIGNAL_CHARS, NetworkGraph
from rl_prior.data.sumo.tools import SumoError, SumoNotInstalledError

LANE_CHANGE_S = 2.0  # duration of a lane change
# SUMO speed mode of a red-light runner: safe speed, max accel and decel kept; right of way and red lights
# disregarded (bits 3 and 4 cleared)
RUNNER_SPEED_MODE = 0b00111
CROSSING_S = 3.0  # how long a solid-line crosser holds the lane it changed into before the stop line


@dataclass
class Track:
    """One vehicle's recording from its first step: box centre, heading, speed, lane (graph id, -1 none),
    position along the lane (m)."""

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
        for i, lid in enumerate(lanes):
            lane = net.network.lanes[lid]
            targets = []
            if i + 1 < len(lanes) and lane.change_left is not None and "passenger" not in lane.change_left:
                targets.append(i + 1)
            if i > 0 and lane.change_right is not None and "passenger" not in lane.change_right:
                targets.append(i - 1)
            if targets:
                out[lid] = (lane.edge, targets)
    return out


def run_simulation(net: NetworkGraph, routes: Path, seed: int, steps: int, dt: float) -> Recording:
    """Simulate ``steps`` steps of ``dt`` on ``net`` with the demand in ``routes``; SUMO's errors (a network
    it cannot load, a route it cannot drive) raise ``SumoError`` naming the files."""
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
    variables = (ls.VAR_POSITION, ls.VAR_ANGLE, ls.VAR_SPEED, ls.VAR_LANE_ID, ls.VAR_LANEPOSITION)
    lane_ids = net.lane_ids
    links = net.signal_ids
    by_tls: dict[str, list[tuple[int, int]]] = {}
    for (tls, link), sig in links.items():
        by_tls.setdefault(tls, []).append((link, sig))
    code = {c: SIGNAL_CODE[s] for c, s in SIGNAL_CHARS.items()}
    signal_codes = np.zeros((steps, len(links)), dtype=np.int8)
    rows: dict[str, list] = {}
    order: list[str] = []
    solid = _solid_sections(net)
    crossers: dict[str, str] = {}  # solid-line crosser -> the last solid-section edge it was sent across
    rng_cross = np.random.default_rng([seed, 5])
    try:
        ls.start(cmd)
    except Exception as err:  # libsumo raises its own TraCIException / FatalTraCIError
        raise SumoError(f"SUMO could not load network {net.network.path} with routes {routes}: {err}") from err
    try:
        rng = np.random.default_rng([seed, 3])
        for tls in sorted(by_tls):  # a random point in each light's cycle
            phases = ls.trafficlight.getAllProgramLogics(tls)[0].phases
            k = int(rng.integers(len(phases)))
            ls.trafficlight.setPhase(tls, k)
            ls.trafficlight.setPhaseDuration(tls, float(rng.uniform(0.5, phases[k].duration)))
        for step in range(steps):
            ls.simulationStep()
            for vid in ls.simulation.getDepartedIDList():
                ls.vehicle.subscribe(vid, variables)
                if "runner" in ls.vehicle.getTypeID(vid):
                    ls.vehicle.setSpeedMode(vid, RUNNER_SPEED_MODE)
                if "crosser" in ls.vehicle.getTypeID(vid):
                    crossers[vid] = ""
                rows[vid] = [step, ls.vehicle.getTypeID(vid), [], ls.vehicle.getLength(vid)]
                order.append(vid)
            results = ls.vehicle.getAllSubscriptionResults()
            for vid in [v for v in crossers if v in results]:
                lane = results[vid][ls.VAR_LANE_ID]
                if lane in solid and crossers[vid] != solid[lane][0]:
                    # into the solid section: change across its divider (SUMO lets this class do it)
                    edge, choices = solid[lane]
                    crossers[vid] = edge
                    ls.vehicle.changeLane(vid, int(choices[int(rng_cross.integers(len(choices)))]), CROSSING_S)
            for vid, res in results.items():
                rows[vid][2].append(
                    (
                        *res[ls.VAR_POSITION],
                        res[ls.VAR_ANGLE],
                        res[ls.VAR_SPEED],
                        lane_ids.get(res[ls.VAR_LANE_ID], -1),
                        res[ls.VAR_LANEPOSITION],
                    )
                )
            for tls, pairs in by_tls.items():
                state = ls.trafficlight.getRedYellowGreenState(tls)
                for link, sig in pairs:
                    signal_codes[step, sig] = code.get(state[link], 0) if link < len(state) else 0
    except Exception as err:
        if isinstance(err, SumoError):
            raise
        raise SumoError(f"SUMO failed while simulating {net.network.path} with routes {routes}: {err}") from err
    finally:
        ls.close()
    tracks = []
    for vid in order:
        start, vtype, samples, length = rows[vid]
        if not samples:
            continue
        a = np.array(samples, dtype=np.float64)
        heading = np.radians(90.0 - a[:, 2])
        direction = np.stack([np.cos(heading), np.sin(heading)], axis=1)
        centre = a[:, 0:2] - direction * (length / 2)  # SUMO's position is the front bumper
        tracks.append(
            Track(
                vid,
                vtype,
                start,
                centre,
                (heading + math.pi) % (2 * math.pi) - math.pi,
                a[:, 3],
                a[:, 4].astype(np.int64),
                a[:, 5],
            )
        )
    return Recording(tracks, signal_codes, steps, dt)
