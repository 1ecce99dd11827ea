"""Scenario -> sample throughput, single process (one core), printed as a table.

AV2 forecasting: scenarios/s and samples/s per core with the time split into parsing (tracks + map),
map priors (traffic rules, reachable lanes, SDV route, masks), rasterisation (input raster) and the rest
(features, TensorDict assembly); the hours to preprocess the full AV2 training split (199,908 scenarios)
on 16 cores are extrapolated from the per-core rate. The simulator, SUMO: scenarios/s per core for the
simulation alone and end to end (simulation + priors + samples with the same sample builder); BENCHMARKS.md
records one run beside the retired highway-env source; a second SUMO row runs the default config on a real
city network (the OpenStreetMap extract of central Helsinki the tests ship, through ``import_osm``). Every
rate is also given as a ratio to 10 scenarios/s/core. Times are the process's CPU time
(``time.process_time``, one thread), so other jobs on a shared machine slow them less than wall time would;
the load average is printed beside them.
Then the data figures of the SUMO issue on the main job's default data and held-out split: turning actors,
actors approaching a red light, logged futures inside the reachable lanes, violators.
WOMD (``--womd``: only it, beside the AV2 rows): the same row for the Waymo Open Motion records under the WOMD
root (parsing = TFRecord + protobuf + map and tracks conversion; target >= 20 scenarios/s/core), the share of
moving vehicles' logged 5 s futures inside their reachable lanes per prediction time (red-light rule on), and
the cache's bytes per sample.

    PYTHONPATH=. python benchmarks/data_throughput.py [--repeats 3] [--sumo-simulations 2] [--skip-av2]
        [--sumo-repeats 3] [--sumo-sample-scenarios 24] [--containment-scenarios 40] [--pedestrian-rate 0.02]
        [--skip-womd] [--skip-city] [--skip-figures]
    PYTHONPATH=. python benchmarks/data_throughput.py --storage   # cache bytes per sample, decoding rate
    PYTHONPATH=. python benchmarks/data_throughput.py --womd [--womd-root PATH] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import shapely
import torch

from rl_prior.actions import Action
from rl_prior.config import DataConfig, TrainConfig
from rl_prior.data import SampleConfig, build_samples, find_av2_forecasting, load_av2_forecasting, prediction_times
from rl_prior.data.actions import action_labels
from rl_prior.data.samples import map_input_raster, map_prior_factory
from rl_prior.data.scenario import VEHICLE_TYPES, ActorType, Scenario
from rl_prior.data.sumo import SumoConfig, import_osm, load_network, simulate
from rl_prior.data.sumo.demand import motor_lane_km
from rl_prior.data.sumo.generate import locate
from rl_prior.data.sumo.netfile import read_network
from rl_prior.data.sumo.simulation import _libsumo
from rl_prior.data.womd.reader import find_womd, load_womd
from rl_prior.geometry import world_to_actor, wrap_angle
from rl_prior.maps.priors import ScenarioPriors
from rl_prior.paths import av2_root, womd_root

AV2_TRAIN_SCENARIOS = 199_908
WOMD_TRAIN_SCENARIOS = 486_995  # WOMD v1.x training split
WOMD_PARSE_TARGET = 20.0  # scenarios / s / core
TARGET = 10.0  # scenarios / s / core
# the retired highway-env source, end to end (simulation + priors + samples), quiet machine
# (docs/benchmarks-history.md)
HIGHWAY_ENV_E2E = 0.44
CITY_OSM = Path(__file__).resolve().parents[1] / "tests" / "data" / "osm" / "helsinki.osm.gz"


class Timed:
    """Wraps the injected producers to accumulate their time."""

    def __init__(self) -> None:
        self.priors = 0.0
        self.raster = 0.0

    def prior_factory(self, *args, **kwargs):
        t = time.process_time()
        masks_of = map_prior_factory(*args, **kwargs)
        self.priors += time.process_time() - t

        def timed(actor):
            t = time.process_time()
            out = masks_of(actor)
            self.priors += time.process_time() - t
            return out

        return timed

    def raster_fn(self, *args):
        t = time.process_time()
        out = map_input_raster(*args)
        self.raster += time.process_time() - t
        return out


def bench_real(
    name: str, items: list, load: Callable[[object], Scenario], repeats: int, config: SampleConfig, train_split: int
) -> tuple[tuple, float]:
    """One row of the per-core table for a recorded source: ``load`` each item ``repeats`` times and build its
    samples (train mode where the scenario has a future); returns the row and the parse-only rate."""
    timer = Timed()
    parse = total = 0.0
    n_scen = n_samples = 0
    for _ in range(repeats):
        for item in items:
            t0 = time.process_time()
            s = load(item)
            t1 = time.process_time()
            mode = "train" if s.has_future else "inference"
            _, counts = build_samples(
                s, config, mode=mode, prior_factory=timer.prior_factory, raster_fn=timer.raster_fn
            )
            t2 = time.process_time()
            parse += t1 - t0
            total += t2 - t0
            n_scen += 1
            n_samples += counts.samples
    rate = n_scen / total
    rest = total - parse - timer.priors - timer.raster
    row = (
        name,
        f"{len(items)} x {repeats}",
        f"{rate:.2f}",
        f"{n_samples / total:.1f}",
        f"{rate / TARGET:.2f}",
        f"{parse / total:.0%}",
        f"{timer.priors / total:.0%}",
        f"{timer.raster / total:.0%}",
        f"{rest / total:.0%}",
        f"{train_split / (rate * 16) / 3600:.1f}",
    )
    return row, n_scen / parse


def bench_av2(repeats: int, config: SampleConfig, times: str) -> list[tuple]:
    dirs = find_av2_forecasting(av2_root())
    return [
        bench_real(f"av2_forecasting, {times}", dirs, load_av2_forecasting, repeats, config, AV2_TRAIN_SCENARIOS)[0]
    ]


def bench_womd(repeats: int, config: SampleConfig, items: list[str]) -> tuple[list[tuple], float]:
    """The AV2 row's columns for WOMD records (train mode: every 1 s from the last observed step); returns the
    rows and the parse-only rate (scenarios/s/core)."""
    row, parse_rate = bench_real("womd, every 1 s", items, load_womd, repeats, config, WOMD_TRAIN_SCENARIOS)
    return [(*row[:-1], f"{row[-1]} (WOMD)")], parse_rate


def womd_containment(items: list[str], config: SampleConfig) -> list[tuple]:
    """tests/test_map_priors_av2.py's measure on WOMD, per prediction time: moving vehicles' (>= 1 m/s) logged
    5 s future waypoints inside the union of their reachable lanes, the red-light rule applied with the
    record's own signal states; also the vehicles whose prior was computed."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from av2_tracks import scenario_vehicles

    per_time: dict[int, list[int]] = {}
    for item in items:
        s = load_womd(item)
        index = s.lane_graph.index
        for t0 in prediction_times(s, config):
            scene = ScenarioPriors(s.lane_graph, s.signal_states_at(t0))
            tally = per_time.setdefault(t0, [0, 0, 0, 0])  # inside, waypoints, vehicles, with signal states
            tally[3] += bool(s.signal_states)
            for v in scenario_vehicles(s, (t0,), tag_steps=False):
                future = v.future[1:]
                ok = np.isfinite(future).all(-1)
                if v.speed < 1.0 or not ok.any():
                    continue
                p = scene.actor(v.position, v.heading, v.length, v.width, v.speed)
                polys = [index.polygons[index.position[lane]] for lane in p.reachable_lanes]
                reach = shapely.union_all(polys) if polys else shapely.Polygon()
                tally[0] += int(shapely.contains_xy(reach, future[ok, 0], future[ok, 1]).sum())
                tally[1] += int(ok.sum())
                tally[2] += 1
    rows = []
    for t0, (inside, n, vehicles, signalled) in sorted(per_time.items()):
        share = f"{inside}/{n} = {inside / max(n, 1):.3f}"
        rows.append((f"step {t0} ({t0 * 0.1:.0f} s)", f"{signalled}", f"{vehicles}", share))
    inside, n = sum(v[0] for v in per_time.values()), sum(v[1] for v in per_time.values())
    vehicles = sum(v[2] for v in per_time.values())
    rows.append(("all", "", f"{vehicles}", f"{inside}/{n} = {inside / max(n, 1):.3f}"))
    return rows


def womd_storage(root: str) -> str:
    """Bytes per sample of the WOMD cache (default ``SampleConfig``) against the 64 KB budget."""
    import tempfile
    from pathlib import Path

    from rl_prior.data import ScenarioSource, build_cache

    with tempfile.TemporaryDirectory() as tmp:
        info = build_cache(ScenarioSource("womd", root=root), SampleConfig(), cache_root=tmp, progress=False)
        disk = sum(f.stat().st_size for f in Path(info.path).rglob("*") if f.is_file())
        per = disk / info.num_samples
        return (
            f"WOMD cache: {info.num_samples} samples, {per / 1e3:.1f} KB/sample on disk ({per / 65536:.2f} of the "
            f"64 KB budget); {len(info.manifest['failures'])} items skipped"
        )


def _sim_row(name, n, t_sim, t_samples, n_samples, timer, sim_n=None) -> tuple:
    total = t_sim / (sim_n or n) * n + t_samples
    rest = t_samples - timer.priors - timer.raster
    return (
        f"{name}, every 1 s",
        f"{n}" + (f" (sim {sim_n})" if sim_n else ""),
        f"{n / total:.2f} ({(sim_n or n) / t_sim:.1f} sim only)",
        f"{n_samples / total:.1f}",
        f"{n / total / TARGET:.2f}",
        f"{t_sim / (sim_n or n) * n / total:.0%} (sim)",
        f"{timer.priors / total:.0%}",
        f"{timer.raster / total:.0%}",
        f"{rest / total:.0%}",
        "",
    )


def bench_sumo(
    n_sims: int,
    n_samples_scenarios: int,
    config: SampleConfig,
    repeats: int = 1,
    cfg: SumoConfig = SumoConfig(),  # noqa: B008 (frozen)
    label: str = "sumo (default layouts)",
) -> tuple[list[tuple], float, float]:
    """SUMO: simulation alone over ``n_sims`` simulations of ``cfg`` (the default: both layouts; networks built
    and libsumo imported beforehand, as a process reuses them; each simulation's fastest of ``repeats`` runs,
    the usual estimate of its cost on a quiet core), then samples of ``n_samples_scenarios`` scenarios spread
    evenly over them (the fastest of ``repeats`` passes). Returns rows, end-to-end scenarios/s and
    simulation-only scenarios/s."""
    for name in cfg.networks:
        load_network(name, cfg.pedestrian_rate > 0)
    _libsumo()
    t_sim, scenarios = fastest_simulations(cfg, n_sims, repeats)
    picked = scenarios[:: max(len(scenarios) // n_samples_scenarios, 1)][:n_samples_scenarios]
    best = None
    for _ in range(repeats):  # the fastest pass, as for the simulations
        timer = Timed()
        t_samples, n_samples = 0.0, 0
        for s in picked:
            t0 = time.process_time()
            _, counts = build_samples(s, config, prior_factory=timer.prior_factory, raster_fn=timer.raster_fn)
            t_samples += time.process_time() - t0
            n_samples += counts.samples
        if best is None or t_samples < best[0]:
            best = (t_samples, n_samples, timer)
    t_samples, n_samples, timer = best
    k = len(picked)
    sim_per = t_sim / len(scenarios)
    row = _sim_row(label, k, sim_per * k, t_samples, n_samples, timer)
    row = (
        row[0],
        f"{k} ({len(scenarios)} simulated)",
        f"{k / (sim_per * k + t_samples):.2f} ({len(scenarios) / t_sim:.1f} sim only)",
        *row[3:],
    )
    return [row], k / (sim_per * k + t_samples), len(scenarios) / t_sim


def bench_city(n_sims: int, n_samples_scenarios: int, config: SampleConfig, repeats: int) -> tuple[list[tuple], str]:
    """The default ``SumoConfig`` on a real city network: the OpenStreetMap extract of central Helsinki the
    tests ship (``tests/data/osm``) through ``import_osm``, as a user's ``network_files``. Returns its row and
    a line on its demand (vehicles demanded, dropped, not inserted, teleported)."""
    out = Path(tempfile.mkdtemp(prefix="rl_prior_city_"))
    net = import_osm(CITY_OSM, out / "helsinki.net.xml")
    cfg = SumoConfig(network_files=(str(net),))
    rows, _, _ = bench_sumo(n_sims, n_samples_scenarios, config, repeats, cfg, "sumo (Helsinki OSM, 0.6 km)")
    counts: dict[str, int] = {}
    for seed in range(n_sims):
        for k, v in simulate(seed, cfg).counts.items():
            counts[k] = counts.get(k, 0) + v
    facts = read_network(net)
    line = (
        f"SUMO city network (tests/data/osm/helsinki.osm.gz): {len(facts.edges)} roads, "
        f"{sum(t == 'traffic_light' for t in facts.node_types.values())} signalised junctions, "
        f"{motor_lane_km(facts):.1f} motor-lane km; over {n_sims} simulations {counts['vehicles_demanded']} vehicles "
        f"demanded, {counts['vehicles_dropped']} dropped, {counts['vehicles_not_inserted_at_end']} waiting to enter at "
        f"the end, {counts['vehicles_teleported']} teleported"
    )
    return rows, line


def fastest_simulations(cfg: SumoConfig, n_sims: int, repeats: int) -> tuple[float, list[Scenario]]:
    """Simulations of seeds ``0 .. n_sims-1``: the sum over seeds of the fastest of ``repeats`` runs (process
    CPU time, the memo cleared before each), and the scenarios they cut."""
    t_sim, scenarios = 0.0, []
    for seed in range(n_sims):
        best = float("inf")
        for _ in range(repeats):
            simulate.cache_clear()
            t0 = time.process_time()
            result = simulate(seed, cfg)
            best = min(best, time.process_time() - t0)
        t_sim += best
        scenarios += [s for s in result.scenarios if isinstance(s, Scenario)]
    return t_sim, scenarios


def bench_pedestrians(rate: float, n_sims: int, repeats: int) -> str:
    """Simulation alone with pedestrians (``SumoConfig.pedestrian_rate``), fastest of ``repeats`` per
    simulation, beside the same without; pedestrians per scenario."""
    out = {}
    for r in (0.0, rate):
        cfg = SumoConfig(pedestrian_rate=r)
        for name in cfg.layouts:
            load_network(name, r > 0)
        t_sim, scenarios = fastest_simulations(cfg, n_sims, repeats)
        walking = [int((s.actor_types == ActorType.PEDESTRIAN).sum()) for s in scenarios]
        out[r] = (len(scenarios) / t_sim, np.mean(walking), np.mean(np.array(walking) > 0))
    (base, _, _), (rate_ped, per, share) = out[0.0], out[rate]
    return (
        f"SUMO simulation alone with pedestrians (pedestrian_rate={rate}): {rate_ped:.1f} scenarios/s/core "
        f"({rate_ped / base:.0%} of the {base:.1f} without); {per:.2f} pedestrians per scenario, {share:.0%} of "
        "scenarios with any"
    )


def _moving_labels(s: Scenario, config: SampleConfig) -> list[tuple[int, int, int]]:
    """``(row, t0, action)`` of each vehicle the sample builder would take at each prediction time (the
    library's action labeller on its 5 s future)."""
    out = []
    for t0 in prediction_times(s, config):
        hist = s.valid[:, t0 - 10 : t0 + 1].sum(1)
        rows = np.nonzero(s.valid[:, t0] & np.isin(s.actor_types, list(VEHICLE_TYPES)) & (hist >= 5))[0]
        steps = t0 + 5 * np.arange(config.num_waypoints)
        pose = np.stack([s.positions[rows, t0, 0], s.positions[rows, t0, 1], s.headings[rows, t0]], axis=1)
        fut = np.stack([world_to_actor(s.positions[r, steps], pose[i]) for i, r in enumerate(rows)])
        head = wrap_angle(s.headings[rows][:, steps] - pose[:, 2:3])
        labels = action_labels(fut, head, s.valid[rows][:, steps], config.waypoint_dt)
        out += [(int(r), t0, int(a)) for r, a in zip(rows, labels, strict=True)]
    return out


def composition(config: SampleConfig, containment_scenarios: int) -> list[tuple[str, str, str]]:
    """The issue's data figures on the main job's default data: its held-out split as ``build_data`` draws
    it (scenario permutation of seed 0, ``val_fraction``)."""
    d = DataConfig()
    cfg = d.sumo
    by_sim: dict[int, list[int]] = {}
    for n in range(d.scenario_seed, d.scenario_seed + d.num_scenarios):
        sim, i = locate(n, cfg)
        by_sim.setdefault(sim, []).append(i)
    scenarios, approach, counts = [], [], {}
    for sim, rows in sorted(by_sim.items()):
        result = simulate(sim, cfg)
        for k, v in result.counts.items():
            counts[k] = counts.get(k, 0) + v
        for i in rows:
            if isinstance(result.scenarios[i], Scenario):
                scenarios.append(result.scenarios[i])
                approach.append(result.step_events[i]["approaching_red"])
    n_val = max(1, round(d.val_fraction * len(scenarios)))
    perm = torch.randperm(len(scenarios), generator=torch.Generator().manual_seed(TrainConfig().seed))
    held_out = sorted(perm[:n_val].tolist())
    tally = {a: 0 for a in Action}
    red = moving = 0
    inside = {True: [0, 0], False: [0, 0]}  # compliant -> [inside, waypoints]
    for j, i in enumerate(held_out):
        s = scenarios[i]
        labelled = _moving_labels(s, config)
        for row, t0, a in labelled:
            tally[Action(a)] += 1
            if a in (Action.STRAIGHT, Action.LEFT, Action.RIGHT):
                moving += 1
                red += bool(approach[i][row, t0 : t0 + 51].any())
        if j < containment_scenarios:
            _containment(s, labelled, inside)
    turning = tally[Action.LEFT] + tally[Action.RIGHT]
    violators = counts["runners"] / counts["vehicles"], counts["crossers"] / counts["vehicles"]
    comp, viol = inside[True], inside[False]
    return [
        ("scenarios (held out)", f"{len(scenarios)} ({n_val})", ""),
        (
            "moving actors in the held-out split: straight / left / right",
            f"{tally[Action.STRAIGHT]} / {tally[Action.LEFT]} / {tally[Action.RIGHT]}",
            ">= 500 left, >= 500 right",
        ),
        ("turning share of moving (held out)", f"{turning / moving:.1%}", ">= 25 %"),
        ("moving actors approaching a red light within 5 s (held out)", f"{red / moving:.1%}", ">= 10 %"),
        (
            f"5 s future of compliant moving vehicles in their reachable lanes ({containment_scenarios} held-out "
            "scenarios)",
            f"{comp[0]}/{comp[1]} = {comp[0] / max(comp[1], 1):.3f}",
            ">= 0.97",
        ),
        ("same for labelled violators", f"{viol[0]}/{viol[1]} = {viol[0] / max(viol[1], 1):.3f}", "(leave them)"),
        (
            "labelled runners / crossers among motor vehicles (f = 0.05)",
            f"{violators[0]:.3f} / {violators[1]:.3f}",
            "f +- 0.05",
        ),
        ("runners that faced a red and ran it", f"{counts['ran_red_runners']}/{counts['faced_red_runners']}", ""),
        (
            "crossers that entered a solid section and crossed",
            f"{counts['crossed_solid_crossers']}/{counts['entered_solid_crossers']}",
            "",
        ),
        (
            "compliant vehicles: red-light runs / solid-line crossings",
            f"{counts['ran_red_compliant']} / {counts['crossed_solid_compliant']}",
            "0 / 0",
        ),
    ]


def _containment(s: Scenario, labelled: list[tuple[int, int, int]], inside: dict) -> None:
    """tests/test_map_priors_av2.py's measure: logged future waypoints (0.5 .. 5 s) inside the union of the
    reachable lanes at the prediction time, for moving vehicles, by compliance."""
    index = s.lane_graph.index
    violator = s.track_labels["red_light_runner"] | s.track_labels["solid_line_crosser"]
    scenes = {}
    for row, t0, a in labelled:
        if a not in (Action.STRAIGHT, Action.LEFT, Action.RIGHT):
            continue
        scene = scenes.setdefault(t0, ScenarioPriors(s.lane_graph, s.signal_states_at(t0)))
        speed = float(np.linalg.norm(s.velocities[row, t0]))
        p = scene.actor(s.positions[row, t0], float(s.headings[row, t0]), *s.box_sizes[row], speed)
        polys = [index.polygons[index.position[lane]] for lane in p.reachable_lanes]
        reach = shapely.union_all(polys) if polys else shapely.Polygon()
        steps = t0 + 5 * np.arange(1, 11)
        ok = s.valid[row, steps]
        fut = s.positions[row, steps][ok]
        tally = inside[not bool(violator[row])]
        tally[0] += int(shapely.contains_xy(reach, fut[:, 0], fut[:, 1]).sum())
        tally[1] += int(ok.sum())


# --- cache storage: bytes per sample and decoding rate (issue 10) ---------------------------------------


def _dense_bytes(td) -> int:
    return sum(v.numel() * v.element_size() for v in td.values(include_nested=True, leaves_only=True))


def bench_storage(batch: int = 64, repeats: int = 5) -> None:
    """The compact cache (``rl_prior.data.storage``) of the AV2 samples with the default ``SampleConfig``:
    bytes per sample on disk against the dense arrays it decodes to, the full-training-split estimate, and
    batches/s of decoding against gathering the same batch from a dense in-memory TensorDict."""
    import tempfile
    from pathlib import Path

    from rl_prior.data import ScenarioSource, build_cache
    from rl_prior.data.dataset import SampleDataset

    with tempfile.TemporaryDirectory() as tmp:
        for dtype in ("float16", "int8"):
            info = build_cache(
                ScenarioSource("av2_forecasting"), SampleConfig(raster_dtype=dtype), cache_root=tmp, progress=False
            )
            ds = SampleDataset(info.path)
            n = len(ds)
            disk = sum(f.stat().st_size for f in Path(info.path).rglob("*") if f.is_file())
            dense = ds[:]
            per_dense = _dense_bytes(dense) / n
            per_disk = disk / n
            per_scenario = n / info.manifest["counts"]["scenarios"]
            full_gb = per_disk * per_scenario * AV2_TRAIN_SCENARIOS / 1e9
            idx = torch.randperm(n, generator=torch.Generator().manual_seed(0))[:batch]
            t = time.process_time()
            for _ in range(repeats):
                ds.samples[idx]
            t_decode = (time.process_time() - t) / repeats
            t = time.process_time()
            for _ in range(repeats):
                dense[idx]
            t_dense = (time.process_time() - t) / repeats
            print(
                f"raster {dtype}: {n} samples, {per_disk / 1e3:.1f} KB/sample on disk vs {per_dense / 1e3:.0f} KB "
                f"dense ({per_dense / per_disk:.0f}x smaller, {per_disk / 65536:.2f} of the 64 KB target); "
                f"{per_scenario:.1f} samples/scenario -> full AV2 train split ({AV2_TRAIN_SCENARIOS:,} scenarios) "
                f"{full_gb:.0f} GB; batch of {batch}: decode {t_decode * 1e3:.1f} ms "
                f"({batch / t_decode:.0f} samples/s/core), dense gather {t_dense * 1e3:.1f} ms "
                f"(decode / gather {t_decode / t_dense:.1f}x)"
            )


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--sumo-simulations", type=int, default=2)
    p.add_argument("--sumo-repeats", type=int, default=3, help="runs per simulation, the fastest counted")
    p.add_argument("--pedestrian-rate", type=float, default=0.02, help="also time SUMO with pedestrians (0: not)")
    p.add_argument("--sumo-sample-scenarios", type=int, default=24, help="SUMO scenarios turned into samples")
    p.add_argument("--containment-scenarios", type=int, default=40)
    p.add_argument("--skip-av2", action="store_true")
    p.add_argument("--skip-womd", action="store_true", help="leave the WOMD row out of the full run")
    p.add_argument("--skip-city", action="store_true", help="no row for the real city network (OSM, Helsinki)")
    p.add_argument("--skip-figures", action="store_true", help="no data figures of the default data (the last table)")
    p.add_argument("--storage", action="store_true", help="only the cache-storage section")
    p.add_argument("--womd", action="store_true", help="only the WOMD section (beside the AV2 rows)")
    p.add_argument("--womd-root", default=None, help="default: $RL_PRIOR_WOMD_ROOT or ../shared/data/womd")
    args = p.parse_args()
    torch.set_num_threads(1)  # per-core figures
    if args.storage:
        bench_storage()
        return
    config = SampleConfig()
    if args.womd:
        main_womd(args, config)
        return
    # warm-up: imports, torch and OpenCV first calls
    rows = []
    if not args.skip_av2:
        build_samples(load_av2_forecasting(find_av2_forecasting(av2_root())[0]), config)
        rows += bench_av2(args.repeats, config, "every 1 s")
        rows += bench_av2(args.repeats, SampleConfig(prediction_stride_s=100.0), "AV2 step 49 only")
    if not args.skip_womd:
        items = find_womd(womd_root(args.womd_root))
        build_samples(load_womd(items[0]), config)  # warm-up
        rows += bench_womd(args.repeats, config, items)[0]
    sumo_rows, sumo_e2e, sumo_sim = bench_sumo(
        args.sumo_simulations, args.sumo_sample_scenarios, config, args.sumo_repeats
    )
    rows += sumo_rows
    city_line = ""
    if not args.skip_city:
        city_rows, city_line = bench_city(args.sumo_simulations, args.sumo_sample_scenarios, config, args.sumo_repeats)
        rows += city_rows
    head = (
        "source",
        "scenarios",
        "scen/s/core",
        "samples/s/core",
        "x target",
        "parse",
        "priors",
        "raster",
        "rest",
        "h AV2 train @16",
    )
    _table(head, rows)
    print(f"\nSUMO simulation alone: {sumo_sim:.1f} scenarios/s/core (target >= 50)")
    print(
        f"SUMO end to end: {sumo_e2e:.2f} scenarios/s/core (target >= 10 x highway-env's 0.44 = 4.4; "
        f"{sumo_e2e / HIGHWAY_ENV_E2E:.1f}x)"
    )
    if city_line:
        print(city_line)
    if args.pedestrian_rate > 0:
        print(bench_pedestrians(args.pedestrian_rate, args.sumo_simulations, args.sumo_repeats))
    print(f"load average (1, 5, 15 min): {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    if not args.skip_figures:
        print()
        _table(("figure (default data)", "measured", "target"), composition(config, args.containment_scenarios))


HEAD = ("source", "scenarios", "scen/s/core", "samples/s/core", "x target", "parse", "priors", "raster", "rest")


def main_womd(args: argparse.Namespace, config: SampleConfig) -> None:
    """The WOMD row beside the AV2 rows (same process), parse rate, containment per prediction time, storage."""
    root = str(womd_root(args.womd_root))
    items = find_womd(root)
    build_samples(load_womd(items[0]), config)  # warm-up: imports, torch and OpenCV first calls
    rows = []
    if not args.skip_av2:
        build_samples(load_av2_forecasting(find_av2_forecasting(av2_root())[0]), config)
        rows += bench_av2(args.repeats, config, "every 1 s")
    womd_rows, parse_rate = bench_womd(args.repeats, config, items)
    rows += womd_rows
    _table((*HEAD, "h train @16"), rows)
    print(
        f"\nWOMD parsing (TFRecord + protobuf + map and tracks): {parse_rate:.1f} scenarios/s/core "
        f"(target >= {WOMD_PARSE_TARGET:.0f}: {parse_rate / WOMD_PARSE_TARGET:.2f}x)"
    )
    print(f"load average (1, 5, 15 min): {' '.join(f'{x:.1f}' for x in os.getloadavg())}\n")
    _table(
        ("WOMD prediction time", "scenarios with signals", "moving vehicles", "5 s future inside reachable lanes"),
        womd_containment(items, config),
    )
    print("\n" + womd_storage(root))
    print("Data: Waymo Open Dataset, Waymo Dataset License Agreement for Non-Commercial Use")


def _table(head: tuple, rows: list[tuple]) -> None:
    widths = [max(len(str(r[i])) for r in [head, *rows]) for i in range(len(head))]
    for r in [head, *rows]:
        print(" | ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)))


if __name__ == "__main__":
    main()
