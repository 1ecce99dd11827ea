"""A SUMO simulation held open in process and driven step by step: the simulator of the closed-loop episodes
(``rl_prior.planning.closed_loop``).

It is the recording's simulation (``simulation.run_simulation``): the same command line, demand and traffic
control (``TrafficControl``), so step ``k`` of a fresh ``LiveSimulation`` is step ``k`` of the recording, bit
for bit, until something is moved. A scenario's start is reached by simulating from step 0
(``run_to``) once; every episode from that scenario runs in a fork of the process from there (``in_fork``:
the child continues the exact in-memory simulation, the parent's is untouched), so all start from that
identical state, whatever drives the SDV, and none replays the simulation again.

Why not ``simulation.saveState`` / ``loadState``: in libsumo 1.28 two loads of one saved state do not
continue alike (measured: with ``--save-state.rng``, ``--save-state.precision 17``,
``--save-state.transportables`` and ``--route-steps 0``, the vehicles' speeds differ at the first step after
each load, SUMO's random speed deviations not being restored), which would break the episodes' determinism.
Replaying from step 0 costs 0.2-1 s on the default layouts (``benchmarks/closed_loop_step.py``), and a
scenario has up to ten rows. Looking ahead from the present (the privileged forecasts) forks as well
(``lookahead``).

Vehicles are moved with ``vehicle.moveToXY`` (``keepRoute=2``: the exact pose, mapped onto the nearest lane,
so the other drivers see the vehicle where it is and react to it); libsumo is one simulation per process,
so one ``LiveSimulation`` may be open at a time, and ``run_simulation`` refuses to start beside it.
"""

from __future__ import annotations

import gc
import math
import os
import pickle
import signal
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TypeVar

import numpy as np

from rl_prior.data.scenario import Scenario
from rl_prior.data.sumo import simulation
from rl_prior.data.sumo.config import SumoConfig
from rl_prior.data.sumo.demand import ACTOR_KINDS, PEDESTRIAN, parse_type_id
from rl_prior.data.sumo.generate import locate, network_of, simulation_routes
from rl_prior.data.sumo.lanegraph import NetworkGraph
from rl_prior.data.sumo.scenarios import NetworkFacts, sdvs_per_window
from rl_prior.data.sumo.simulation import TrafficControl, box_pose, lights_by_tls, signal_codes_of, sumo_command
from rl_prior.data.sumo.tools import SumoError

T = TypeVar("T")
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGKILL)  # a forked child stopped, not crashed
EXACT_POSE = 2  # moveToXY's keepRoute: the pose as given, on whatever lane is nearest


@dataclass
class Snapshot:
    """Every vehicle and pedestrian after one step: ids, SUMO type ids (``PEDESTRIAN`` for a person), box
    centres ``xy [n, 2]``, ``heading [n]`` (rad, world frame), ``speed [n]``, SUMO lane ids (``""`` for a
    person), box sizes ``[n, 2]`` (``demand.ACTOR_KINDS``, as the scenarios hold them), the signal codes of
    the lane graph's signals ``[num_signals]``, and the vehicles SUMO reports colliding this step."""

    step: int
    ids: list[str]
    vtypes: list[str]
    xy: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    lane: list[str]
    size: np.ndarray
    signal_codes: np.ndarray
    colliding: frozenset[str]

    def index(self) -> dict[str, int]:
        return {vid: i for i, vid in enumerate(self.ids)}


@dataclass(frozen=True)
class ScenarioStart:
    """Where a SUMO scenario lives in its simulation: the seed, and the simulation step of the scenario's
    first step (``Scenario`` step ``j`` is simulation step ``first_step + j``)."""

    seed: int
    first_step: int


def scenario_start(n: int, cfg: SumoConfig) -> ScenarioStart:
    """Scenario ``n`` of the source (``generate.locate``) as its simulation and first step."""
    seed, index = locate(n, cfg)
    facts = NetworkFacts.of(network_of(cfg, seed))
    window = index // sdvs_per_window(cfg, facts)
    first = round(cfg.warmup_s / cfg.dt) + window * round(cfg.scenario_stride_s / cfg.dt)
    return ScenarioStart(seed, first)


MAX_CONNECTOR_LANES = 3  # junction lanes in a row between two route edges (a left turn's via lanes)


def route_lanes_of_edges(net: NetworkGraph, edges: Sequence[str], known: Sequence[int] = ()) -> tuple[int, ...]:
    """Lane-graph ids along SUMO route ``edges``, in route order: every lane of each edge, then the junction
    lanes leading from it to the next edge (up to ``MAX_CONNECTOR_LANES`` in a row, by successor links); none
    of the edges of the ``known`` lanes (the route there is known to the lane: the others of those edges, a
    parallel lane or turn, are not on it)."""
    by_edge: dict[str, list[int]] = {}
    edge_of: dict[int, str] = {}
    for sumo_id, i in net.lane_ids.items():
        edge_of[i] = sumo_id.rsplit("_", 1)[0]
        by_edge.setdefault(edge_of[i], []).append(i)
    internal = {i for sumo_id, i in net.lane_ids.items() if sumo_id.startswith(":")}
    covered = {edge_of[i] for i in known if i in edge_of}
    segments = net.graph.segments
    out: list[int] = []
    for k, edge in enumerate(edges):
        lanes = sorted(by_edge.get(edge, []))
        out += [i for i in lanes if i not in out]
        if k + 1 == len(edges):
            break
        target = set(by_edge.get(edges[k + 1], []))
        paths = [[i] for i in lanes]
        for _ in range(MAX_CONNECTOR_LANES):
            paths = [[*p, x] for p in paths for x in segments[p[-1]].successors if x in internal and x in segments]
            for p in paths:
                if target & set(segments[p[-1]].successors):
                    out += [x for x in p[1:] if x not in out]
    return tuple(i for i in out if edge_of[i] not in covered)


class LiveSimulation:
    """Simulation ``seed`` of ``cfg`` in process (module docstring); use as a context manager (it closes SUMO)."""

    def __init__(self, seed: int, cfg: SumoConfig) -> None:
        if simulation.LIVE:
            raise SumoError("a live SUMO simulation is already open in this process (libsumo runs one at a time)")
        self.cfg, self.seed = cfg, seed
        self.net: NetworkGraph = network_of(cfg, seed)
        self.ls: ModuleType = simulation._libsumo()
        self.by_tls = lights_by_tls(self.net)
        self.control = TrafficControl(self.net, seed, cfg.dt, cfg.action_step_s, cfg.green_scale)
        self.step_index = -1  # the recording's step index of the current state (-1: before the first)
        self.live: dict[str, str] = {}  # vehicle -> type id, in order of departure
        self.lengths: dict[str, float] = {}
        self._codes = np.zeros(len(self.net.signal_ids), dtype=np.int8)
        # SUMO reads it in chunks as it goes: deleted on close; named apart from the recording's own
        self.routes, _ = simulation_routes(seed, cfg, "-live")
        try:
            # SUMO counts a gap below the follower's minimum gap (2.5 m) as a collision by default; a
            # cross-check of the box checker wants overlapping vehicles only (detection: driving is unchanged)
            overlap_only = ["--collision.mingap-factor", "0"]
            self.ls.start(sumo_command(self.net, self.routes, seed, cfg.dt, cfg.action_step_s) + overlap_only)
        except Exception as err:  # libsumo's TraCIException / FatalTraCIError
            self.routes.unlink(missing_ok=True)
            raise SumoError(f"SUMO could not load network {self.net.network.path}: {err}") from err
        simulation.LIVE.append(self)
        try:
            self.control.start(self.ls, self.by_tls)
        except Exception as err:
            self.close()
            raise SumoError(f"SUMO could not set the lights of {self.net.network.path}: {err}") from err

    def __enter__(self) -> LiveSimulation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self in simulation.LIVE:
            simulation.LIVE.remove(self)
            self.ls.close()
            self.routes.unlink(missing_ok=True)

    def step(self, moves: Mapping[str, tuple[np.ndarray, float]] | None = None) -> Snapshot:
        """One step; each vehicle of ``moves`` (id -> box centre ``[2]`` and heading, world frame) is placed
        there (``moveToXY``) instead of driving itself. Returns the state after the step."""
        v = self.ls.vehicle
        for vid, (centre, heading) in (moves or {}).items():
            half = self.lengths[vid] / 2
            front = (centre[0] + half * math.cos(heading), centre[1] + half * math.sin(heading))
            v.moveToXY(vid, "", -1, front[0], front[1], 90.0 - math.degrees(heading), EXACT_POSE)
        self._advance()
        return self.snapshot()

    def run_to(self, step: int) -> Snapshot:
        """Simulate (SUMO driving everyone) until the state is that of step ``step``; returns it."""
        if step < self.step_index:
            raise ValueError(f"LiveSimulation.run_to({step}): already at step {self.step_index}")
        while self.step_index < step:
            self._advance()
        return self.snapshot()

    def _advance(self) -> None:
        """One SUMO step and the recording's traffic control after it (``run_simulation``'s order)."""
        v = self.ls.vehicle
        try:
            self.ls.simulationStep()
        except Exception as err:
            raise SumoError(f"SUMO failed at step {self.step_index + 1} of simulation {self.seed}: {err}") from err
        self.step_index += 1
        for vid in self.ls.simulation.getArrivedIDList():
            self.live.pop(vid, None)
        for vid in self.ls.simulation.getDepartedIDList():
            vtype = v.getTypeID(vid)
            self.control.departed(self.ls, vid, vtype)
            self.live[vid] = vtype
            self.lengths[vid] = v.getLength(vid)
        self.control.steer(self.ls, self.live, v.getLaneID)

    def route_lanes(self, vid: str, known: Sequence[int] = ()) -> tuple[int, ...]:
        """The lanes of vehicle ``vid``'s SUMO route from its current edge on, but for the edges of the
        ``known`` lanes (``route_lanes_of_edges``)."""
        v = self.ls.vehicle
        return route_lanes_of_edges(self.net, v.getRoute(vid)[max(0, v.getRouteIndex(vid)) :], known)

    def snapshot(self) -> Snapshot:
        """The state now (``Snapshot``)."""
        v, p = self.ls.vehicle, self.ls.person
        ids = list(self.live)
        persons = list(p.getIDList())
        n = len(ids) + len(persons)
        front = np.array([v.getPosition(i) for i in ids] + [p.getPosition(i) for i in persons]).reshape(n, 2)
        angle = np.array([v.getAngle(i) for i in ids] + [p.getAngle(i) for i in persons])
        length = np.array([self.lengths[i] for i in ids] + [p.getLength(i) for i in persons])
        xy, heading = box_pose(front, angle, length)
        vtypes = [self.live[i] for i in ids] + [PEDESTRIAN] * len(persons)
        kinds = [ACTOR_KINDS[parse_type_id(t)[0]] for t in vtypes]
        for tls, (link, sig) in self.by_tls.items():
            self._codes[sig] = signal_codes_of(self.ls, tls, link)
        return Snapshot(
            step=self.step_index,
            ids=ids + persons,
            vtypes=vtypes,
            xy=xy,
            heading=heading,
            speed=np.array([v.getSpeed(i) for i in ids] + [p.getSpeed(i) for i in persons]),
            lane=[v.getLaneID(i) for i in ids] + [""] * len(persons),
            size=np.array([(k.length, k.width) for k in kinds]).reshape(n, 2),
            signal_codes=self._codes.copy(),
            colliding=frozenset(self.ls.simulation.getCollidingVehiclesIDList()),
        )

    def lookahead(
        self, steps: int, moves: Callable[[int, Snapshot], Mapping[str, tuple[np.ndarray, float]]] | None = None
    ) -> list[Snapshot]:
        """The next ``steps`` states of the simulation as it is now, simulated in a forked child (``in_fork``:
        this simulation stays where it is): SUMO drives every vehicle but those ``moves(j, state)`` places at
        the ``j``-th step ahead (``step``'s moves, from the state before it)."""

        def ahead(sim: LiveSimulation) -> list[Snapshot]:
            out, snap = [], sim.snapshot()
            for j in range(steps):
                snap = sim.step(None if moves is None else moves(j, snap))
                out.append(snap)
            return out

        return self.in_fork(ahead, f"lookahead of {steps} steps")

    def in_fork(self, work: Callable[[LiveSimulation], T], what: str = "work") -> T:
        """``work(simulation)`` run in a forked child of this process, which continues the exact in-memory
        simulation (SUMO's random streams included) while this one stays where it is: what ``work`` returns
        (pickled back through a pipe), or what it raised, raised here; ``SumoCrash`` when the child died (a
        SUMO segfault), so the caller goes on. The child runs torch at one thread: libgomp's thread pool
        does not survive ``fork`` (a child of a process that ran a parallel op hangs in its next one)."""
        r, w = os.pipe()
        gc.freeze()  # the child's collections then leave the parent's objects (and their pages) untouched
        try:
            pid = os.fork()
        except BaseException:  # no child: the parent's collections as they were
            gc.unfreeze()
            raise
        if pid == 0:  # the child: work, send, leave without closing the parent's SUMO or its files
            code = 0
            try:
                os.close(r)
                for stop in STOP_SIGNALS[:2]:  # stopped, the child dies by the signal (not a failed work)
                    signal.signal(stop, signal.SIG_DFL)
                reopen_private(self.routes)
                if "torch" in sys.modules:
                    sys.modules["torch"].set_num_threads(1)
                try:
                    result: tuple[bool, object] = (True, work(self))
                except Exception as err:  # noqa: BLE001 (raised again in the parent)
                    result = (False, err)
                try:
                    data = pickle.dumps(result)
                except Exception as err:  # noqa: BLE001 (an exception that does not pickle: its text)
                    data = pickle.dumps((False, SumoError(f"{what} failed in the child: {result[1]!r} ({err})")))
                with os.fdopen(w, "wb") as f:
                    f.write(data)
            except BaseException:  # noqa: BLE001 (the parent reports it: nothing arrives)
                code = 1
            os._exit(code)
        gc.unfreeze()
        os.close(w)
        try:
            with os.fdopen(r, "rb") as f:
                data = f.read()
        finally:
            _, status = os.waitpid(pid, 0)
        where = f"{what} from step {self.step_index} of simulation {self.seed}"
        if os.WIFSIGNALED(status) and os.WTERMSIG(status) in STOP_SIGNALS:
            raise InterruptedError(f"the {where} was stopped (signal {os.WTERMSIG(status)})")
        if os.WIFSIGNALED(status):
            raise SumoCrash(f"SUMO crashed (signal {os.WTERMSIG(status)}) in the {where}")
        if status != 0 or not data:
            raise SumoError(f"the {where} failed in the child (exit status {status})")
        ok, value = pickle.loads(data)
        if not ok:
            raise value
        return value


class SumoCrash(SumoError):
    """A forked simulation died (``LiveSimulation.in_fork``): SUMO segfaults on some poses."""


def reopen_private(path: Path) -> None:
    """In a forked child: each descriptor this process holds on ``path`` gets an open file of its own at the
    same offset. A file opened before ``fork`` is shared with the parent, offset included, and SUMO reads
    its routes as the simulation goes (``--route-steps``): a child reading on would move the parent's
    offset past what the parent has not read yet."""
    target = os.path.realpath(path)
    for name in os.listdir("/proc/self/fd") if os.path.isdir("/proc/self/fd") else ():
        try:
            if os.readlink(f"/proc/self/fd/{name}") != target:
                continue
            fd = int(name)
            own = os.open(target, os.O_RDONLY)
        except OSError:  # closed meanwhile, or the listing's own descriptor
            continue
        os.lseek(own, os.lseek(fd, 0, os.SEEK_CUR), os.SEEK_SET)
        os.dup2(own, fd)
        os.close(own)


def check_start(scenario: Scenario, snap: Snapshot, row: int, step: int) -> None:
    """Raise ``SumoError`` unless track ``row`` of ``scenario`` at step ``step`` is where the live simulation
    has it (the live simulation is the recording's: a mismatch means another config or demand)."""
    vid = scenario.track_ids[row]
    at = snap.index().get(vid)
    if at is None or not np.allclose(snap.xy[at], scenario.positions[row, step], atol=1e-6):
        where = None if at is None else snap.xy[at].tolist()
        raise SumoError(
            f"scenario {scenario.scenario_id}: the live simulation has {vid} at {where}, the recording at "
            f"{scenario.positions[row, step].tolist()} (step {step}): not the scenario's simulation (its config?)"
        )
