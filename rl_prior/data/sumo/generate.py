"""SUMO scenarios from a seed: build (or reuse) the network, draw the demand, simulate, cut into scenarios.

Deterministic from ``(seed, SumoConfig)``: the demand and the SDV choice come from generators seeded by the
seed, and SUMO runs with ``--seed``. The scenarios of a source are those of simulations 0, 1, ... in order,
``per_simulation(cfg, seed)`` each (``locate``: scenario ``n`` -> simulation and index); a process keeps its
last simulations (``functools.lru_cache``) so loading the scenarios of one simulation one by one runs it once.
``generate_scenarios`` runs simulations in parallel processes with a progress bar; a scenario that fails is
skipped and counted.
"""

from __future__ import annotations

import atexit
import logging
import shutil
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import lru_cache
from multiprocessing import get_context
from pathlib import Path

from tqdm import tqdm

from rl_prior.data.scenario import Scenario
from rl_prior.data.sumo.config import SumoConfig
from rl_prior.data.sumo.demand import write_routes
from rl_prior.data.sumo.lanegraph import NetworkGraph, network_lane_graph
from rl_prior.data.sumo.netfile import read_network
from rl_prior.data.sumo.networks import build_layout, layout_file_stem
from rl_prior.data.sumo.scenarios import NetworkFacts, cut_scenarios, first_recorded_step, sdvs_per_window
from rl_prior.data.sumo.simulation import run_simulation
from rl_prior.data.sumo.tools import SumoError

log = logging.getLogger(__name__)
_WORKDIR: Path | None = None
DEFAULT_CONFIG = SumoConfig()


def _workdir() -> Path:
    global _WORKDIR
    if _WORKDIR is None:
        _WORKDIR = Path(tempfile.mkdtemp(prefix="rl_prior_sumo_"))
        atexit.register(shutil.rmtree, _WORKDIR, True)
    return _WORKDIR


@lru_cache(maxsize=8)
def load_network(name: str, sidewalks: bool = False) -> NetworkGraph:
    """A default layout (built once per process; with sidewalks and crossings when asked) or a user's
    ``.net.xml`` (as it is), as a lane graph."""
    if name.endswith(".xml"):
        path = Path(name)
    else:
        folder = layout_file_stem(name) + ("-sidewalks" if sidewalks else "")
        path = build_layout(name, _workdir() / folder, sidewalks=sidewalks)
    return network_lane_graph(read_network(path))


def network_of(cfg: SumoConfig, seed: int) -> NetworkGraph:
    """The network simulation ``seed`` runs on."""
    return load_network(cfg.networks[seed % len(cfg.networks)], cfg.pedestrian_rate > 0)


@lru_cache(maxsize=8)
def _facts(name: str, sidewalks: bool) -> NetworkFacts:
    return NetworkFacts.of(load_network(name, sidewalks))


def per_simulation(cfg: SumoConfig, seed: int) -> int:
    """Scenarios of simulation ``seed``: windows x scenarios per window on its network."""
    name = cfg.networks[seed % len(cfg.networks)]
    return cfg.scenarios_per_simulation * sdvs_per_window(cfg, _facts(name, cfg.pedestrian_rate > 0))


def locate(n: int, cfg: SumoConfig = DEFAULT_CONFIG) -> tuple[int, int]:
    """Scenario ``n`` of the source as ``(simulation seed, index in it)``: simulations in seed order, each
    holding ``per_simulation`` scenarios (the networks take turns, so the counts repeat every cycle of them)."""
    counts = [per_simulation(cfg, k) for k in range(len(cfg.networks))]
    cycle, rest = divmod(n, sum(counts))
    for k, count in enumerate(counts):
        if rest < count:
            return cycle * len(counts) + k, rest
        rest -= count
    raise AssertionError("unreachable")


def simulation_steps(cfg: SumoConfig) -> int:
    """Steps of one simulation: the warm-up and every window."""
    return round((cfg.warmup_s + (cfg.scenarios_per_simulation - 1) * cfg.scenario_stride_s + cfg.scenario_s) / cfg.dt)


def simulation_routes(seed: int, cfg: SumoConfig, tag: str = "") -> tuple[Path, int]:
    """The demand of simulation ``seed``, written to a route file in the process's work folder, its name
    ending in ``tag`` (the caller deletes it), and the number of vehicles it demands."""
    name = cfg.networks[seed % len(cfg.networks)]
    routes = _workdir() / f"{Path(name).stem}-{seed}{tag}.rou.xml"
    junctions = len(_facts(name, cfg.pedestrian_rate > 0).junctions)
    vehicles = write_routes(network_of(cfg, seed).network, cfg, seed, simulation_steps(cfg) * cfg.dt, routes, junctions)
    return routes, vehicles


@dataclass
class SimulationResult:
    scenarios: list[Scenario | str]  # a Scenario, or why it could not be made
    # rule events (``scenarios.cut_scenarios``), the vehicles demanded and SUMO's drops (``Recording.counts``)
    counts: dict[str, int] = field(default_factory=dict)
    step_events: list[dict | None] = field(default_factory=list)  # per scenario, e.g. "approaching_red" [A, T]


@lru_cache(maxsize=2)
def simulate(seed: int, cfg: SumoConfig = DEFAULT_CONFIG) -> SimulationResult:
    """Simulation ``seed`` cut into its ``per_simulation(cfg, seed)`` scenarios, with the rule-event counts."""
    name = cfg.networks[seed % len(cfg.networks)]
    ng = network_of(cfg, seed)
    steps = simulation_steps(cfg)
    routes, vehicles = simulation_routes(seed, cfg)
    try:
        rec = run_simulation(
            ng, routes, seed, steps, cfg.dt, first_recorded_step(cfg), cfg.action_step_s, cfg.green_scale
        )
    finally:
        routes.unlink(missing_ok=True)
    scenarios, counts, step_events = cut_scenarios(rec, ng, cfg, seed, Path(name).stem.removesuffix(".net"))
    if rec.counts["vehicles_dropped"]:
        log.warning(
            "SUMO simulation %d on %s: %d of %d vehicles dropped (SUMO could not insert them)",
            seed,
            name,
            rec.counts["vehicles_dropped"],
            vehicles,
        )
    return SimulationResult(scenarios, {**counts, **rec.counts, "vehicles_demanded": vehicles}, step_events)


def load_scenario(n: int, cfg: SumoConfig = DEFAULT_CONFIG) -> Scenario:
    """Scenario ``n`` (see the module docstring); one that could not be made raises ``SumoError``."""
    seed, index = locate(n, cfg)
    result = simulate(seed, cfg).scenarios[index]
    if isinstance(result, str):
        raise SumoError(f"SUMO scenario {n}: {result}")
    return result


def _simulate_one(args: tuple[int, SumoConfig]) -> tuple[int, SimulationResult | str]:
    seed, cfg = args
    try:
        return seed, simulate(seed, cfg)
    except SumoError as err:
        return seed, str(err)


@dataclass
class Generated:
    scenarios: list[Scenario]
    failed: list[str]  # one message per scenario that could not be made
    counts: dict[str, int]


def generate_scenarios(
    seeds: Iterable[int], cfg: SumoConfig = DEFAULT_CONFIG, workers: int = 1, progress: bool = False
) -> Generated:
    """Every scenario of simulations ``seeds`` (in seed order, the same for any ``workers``); a failed
    simulation or scenario is skipped and counted in ``failed``."""
    jobs = [(s, cfg) for s in seeds]
    if workers > 1:
        pool = get_context("spawn").Pool(workers)
        results = pool.imap(_simulate_one, jobs)
    else:
        pool, results = None, map(_simulate_one, jobs)
    out = Generated([], [], {})
    try:
        for seed, res in tqdm(results, total=len(jobs), desc="SUMO simulations", disable=not progress):
            if isinstance(res, str):
                out.failed += [res] * per_simulation(cfg, seed)
                continue
            for k, v in res.counts.items():
                out.counts[k] = out.counts.get(k, 0) + v
            for s in res.scenarios:
                (out.failed.append(f"simulation {seed}: {s}") if isinstance(s, str) else out.scenarios.append(s))
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return out
