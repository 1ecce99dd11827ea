"""SUMO traffic on the default layouts: determinism bit for bit, composition (turns, vehicle mix), the
violators and their labels, and compliant vehicles that never break a rule."""

from __future__ import annotations

import hashlib
from dataclasses import fields, replace
from importlib.metadata import version

import numpy as np
import pytest
from sumo_configs import SMALL, VIOLATORS

from rl_prior import keys
from rl_prior.actions import Action
from rl_prior.data.actions import action_labels
from rl_prior.data.samples import SampleConfig, build_samples, prediction_times
from rl_prior.data.scenario import VEHICLE_TYPES, ActorType, Scenario
from rl_prior.data.sumo import SumoConfig, generate_scenarios, load_network, load_scenario, simulate
from rl_prior.data.sumo.generate import locate, per_simulation
from rl_prior.geometry import world_to_actor, wrap_angle
from rl_prior.maps.association import AssociationConfig, associate_lanes
from rl_prior.maps.raster import INPUT_CHANNELS, input_raster
from rl_prior.maps.reachability import sdv_route
from rl_prior.maps.rules import apply_traffic_rules, lane_graph_edges


def _same(a: Scenario, b: Scenario) -> bool:
    for f in fields(Scenario):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "lane_graph":
            continue
        if isinstance(x, np.ndarray):
            if x.dtype != y.dtype or not np.array_equal(x, y):
                return False
        elif isinstance(x, dict):
            if x.keys() != y.keys() or not all(np.array_equal(x[k], y[k]) for k in x):
                return False
        elif x != y:
            return False
    return True


def test_same_seed_same_scenarios_bit_for_bit():
    simulate.cache_clear()
    first = simulate(1, SMALL).scenarios
    simulate.cache_clear()
    again = simulate(1, SMALL).scenarios
    assert len(first) == len(again) == 18  # 3 windows x one per junction of grid3x2 (6)
    assert all(_same(a, b) for a, b in zip(first, again, strict=True))
    other = simulate(2, SMALL).scenarios
    assert not _same(first[0], other[0])


@pytest.mark.slow
def test_parallel_generation_equals_sequential():
    one = generate_scenarios([3, 4], SMALL, workers=1)
    two = generate_scenarios([3, 4], SMALL, workers=2, progress=True)
    assert len(one.scenarios) == len(two.scenarios) == 36 - len(one.failed)  # 2 simulations x 3 windows x 6
    assert one.failed == two.failed and one.counts == two.counts
    assert all(_same(a, b) for a, b in zip(one.scenarios, two.scenarios, strict=True))


def test_scenarios_are_av2_like():
    """110 steps at 10 Hz; the SDV (row 0) is a compliant motor vehicle logged throughout that crosses a
    junction, one scenario per junction; no actor is in two scenarios of one window; labels per track."""
    scenarios = simulate(1, SMALL).scenarios
    for s in scenarios:
        assert s.num_steps == 110 and s.dt == pytest.approx(0.1) and s.source == "sumo"
        assert s.valid[s.sdv_index].all() and s.actor_types[s.sdv_index] in VEHICLE_TYPES
        assert not s.track_labels["red_light_runner"][0] and not s.track_labels["solid_line_crosser"][0]
        assert any(s.lane_graph.segments[lane].is_intersection for lane in s.sdv_route)
        assert set(s.track_labels) >= {"red_light_runner", "solid_line_crosser"}
        assert set(s.violations) == {"red_light", "solid_line"}
        assert set(s.signal_states) == set(s.lane_graph.signals)
    for w in range(3):
        window = scenarios[6 * w : 6 * w + 6]
        ids = [t for s in window for t in s.track_ids]
        assert len(ids) == len(set(ids))
        sdv_junctions = {_first_junction(s) for s in window}
        assert len(sdv_junctions) >= 5  # a junction no SDV candidate crossed gets a second SDV elsewhere
    assert load_scenario(18 + 5, SMALL) is scenarios[5]  # scenario n: simulation n // 18, its scenario n % 18


def _first_junction(s: Scenario) -> str:
    """The junction the SDV crosses first: its first junction path (SUMO internal lanes are named ":<node>_")."""
    lanes = s.lane_graph.segments
    path = next(lane for lane in s.sdv_route if lanes[lane].is_intersection)
    return [k for k, v in load_network(s.city).lane_ids.items() if v == path][0][1:].rsplit("_", 2)[0]


def test_scenario_numbers_follow_the_networks():
    """Default layouts: simulation 0 (grid3x2) holds 20 x 6 scenarios, 1 (grid2x2) 20 x 4, then again."""
    assert [per_simulation(SumoConfig(), seed) for seed in range(3)] == [120, 80, 120]
    assert locate(0) == (0, 0) and locate(119) == (0, 119) and locate(120) == (1, 0) and locate(200) == (2, 0)
    assert locate(205, SumoConfig(sdvs_per_window=4)) == (2, 45)


# ``_digest`` of simulation 1 of SMALL made by the code before the recording change (f71a611: per-vehicle
# subscriptions, every step recorded, per-step loops in the cutting), SUMO 1.28.0
PREVIOUS_DIGEST = "5476ac2e102295e30bc63fbbcb760d486123f6460b2141e370297df8b644a398"


def _digest(scenarios: list[Scenario | str]) -> str:
    """sha256 over every scenario's ids, arrays, labels, violations, signal states and SDV route."""
    h = hashlib.sha256()
    for s in scenarios:
        if isinstance(s, str):
            h.update(s.encode())
            continue
        h.update(" ".join([s.scenario_id, *s.track_ids]).encode())
        for a in (s.actor_types, s.positions, s.headings, s.velocities, s.box_sizes, s.valid):
            h.update(np.ascontiguousarray(a).tobytes())
        for d in (s.track_labels, s.violations, s.signal_states):
            for k in sorted(d):
                h.update(str(k).encode() + np.ascontiguousarray(d[k]).tobytes())
        h.update(np.array(s.sdv_route, dtype=np.int64).tobytes())
    return h.hexdigest()


@pytest.mark.skipif(version("libsumo") != "1.28.0", reason="the digest was recorded with SUMO 1.28.0")
def test_previous_recording_reproduced_bit_for_bit():
    """The recording change (getters, the warm-up simulated but not recorded, vectorised cutting) keeps the
    output: with the previous defaults (drivers deciding every step, 4 SDVs per window) simulation 1 of SMALL
    is bit for bit what the code before it made."""
    cfg = replace(SMALL, action_step_s=None, sdvs_per_window=4, pedestrian_rate=0.0)
    assert _digest(simulate(1, cfg).scenarios) == PREVIOUS_DIGEST


def _labels(scenarios: list[Scenario]) -> np.ndarray:
    """The library's action labels of the vehicles at the prediction times (every 1 s, 1 s history, 5 s)."""
    out = []
    for s in scenarios:
        for t0 in range(19, 60, 10):
            rows = np.nonzero(s.valid[:, t0] & np.isin(s.actor_types, list(VEHICLE_TYPES)))[0]
            steps = t0 + 5 * np.arange(11)
            pose = np.stack([s.positions[rows, t0, 0], s.positions[rows, t0, 1], s.headings[rows, t0]], axis=1)
            fut = np.stack([world_to_actor(s.positions[r, steps], pose[i]) for i, r in enumerate(rows)])
            head = wrap_angle(s.headings[rows][:, steps] - pose[:, 2:3])
            out.append(action_labels(fut, head, s.valid[rows][:, steps], 0.5))
    return np.concatenate(out)


@pytest.mark.slow
def test_default_demand_turns_and_vehicle_mix():
    """Default shares (45 % left, 45 % right per junction). Simulation 0 of the default config (80 scenarios):
    at least 20 % of moving vehicles turn (23.9 % measured on the default data's held-out half, 571 left and 542
    right per seed; 30 % before calibration: BENCHMARKS.md), left and right within a factor 2 of each other;
    buses and cyclists present."""
    scenarios = [s for s in simulate(0).scenarios if isinstance(s, Scenario)]
    labels = _labels(scenarios)
    left, right = (labels == Action.LEFT).sum(), (labels == Action.RIGHT).sum()
    moving = np.isin(labels, [Action.STRAIGHT, Action.LEFT, Action.RIGHT]).sum()
    assert (left + right) / moving >= 0.20
    assert 0.5 <= left / right <= 2.0
    types = np.concatenate([s.actor_types for s in scenarios])
    assert (types == ActorType.BUS).sum() > 0 and (types == ActorType.CYCLIST).sum() > 0


def test_every_sdv_route_holds_the_sdvs_own_lane():
    """At every prediction time of simulation 0's first 40 scenarios, the SDV's route (to the lane of its logged
    5 s position) is found and holds a lane the SDV is on: before the reverse search reached past the bound by
    the SDV's arc along its lane, 53 of 200 such routes on the default data missed it."""
    config = SampleConfig()
    stride = round(config.waypoint_dt / 0.1)
    checked = 0
    for s in [s for s in simulate(0).scenarios if isinstance(s, Scenario)][:40]:
        i = s.sdv_index
        for t0 in prediction_times(s, config, "train"):
            steps = t0 + stride * np.arange(1, config.num_waypoints)
            if not s.valid[i, t0] or steps[-1] >= s.num_steps:
                continue
            future = np.where(s.valid[i, steps][:, None], s.positions[i, steps], np.nan)
            speed = float(np.linalg.norm(s.velocities[i, t0]))
            pose = (s.positions[i, t0], float(s.headings[i, t0]), *s.box_sizes[i])
            route = sdv_route(
                s.lane_graph,
                apply_traffic_rules(s.lane_graph, s.signal_states_at(t0)),
                *pose[:2],
                future,
                *pose[2:],
                speed,
                unruled_edges=lane_graph_edges(s.lane_graph),
            )
            own = associate_lanes(s.lane_graph, *pose, AssociationConfig()).lanes
            assert route.status in ("ok", "unruled") and set(own) & route.lanes, (s.scenario_id, t0, route.status)
            checked += 1
    assert checked >= 150


def test_no_turns_configured_no_turns_logged():
    """The uncalibrated drivers, as SMALL (``tests/sumo_configs.py``): the turn shares are what is tested, and
    this seed's simulation under the denser uncalibrated demand fills its first window."""
    cfg = SumoConfig.uncalibrated(
        layouts=("grid3x2",), warmup_s=40.0, scenarios_per_simulation=3, turn_left=0.0, turn_right=0.0
    )
    labels = _labels(simulate(1, cfg).scenarios)
    moving = np.isin(labels, [Action.STRAIGHT, Action.LEFT, Action.RIGHT]).sum()
    assert moving > 200 and np.isin(labels, [Action.LEFT, Action.RIGHT]).sum() <= 0.01 * moving


def test_violators_fractions_and_labels():
    """Runner and crosser fractions 0.3 of motor vehicles: the labelled fractions match within 3 binomial
    standard errors; runners that faced a red ran it (measured 5/6 .. 65/73, >= 0.7 asserted over two
    simulations), crossers entering a solid section crossed it (measured 44/99, >= 0.25 asserted); compliant
    vehicles: zero red-light runs and zero solid-line crossings (SUMO enforces both)."""
    counts: dict[str, int] = {}
    for seed in (0, 1):
        for k, v in simulate(seed, VIOLATORS).counts.items():
            counts[k] = counts.get(k, 0) + v
    n = counts["vehicles"]
    se = np.sqrt(0.3 * 0.7 / n)
    for name in ("runners", "crossers"):
        assert abs(counts[name] / n - 0.3) <= 3 * se + 0.05, (name, counts)  # + 0.05: survivorship per window
    assert counts["ran_red_compliant"] == 0 and counts["crossed_solid_compliant"] == 0
    assert counts["faced_red_runners"] >= 5
    assert counts["ran_red_runners"] >= 0.7 * counts["faced_red_runners"]
    assert counts["crossed_solid_crossers"] >= 0.25 * counts["entered_solid_crossers"]


def test_no_violators_configured_none_labelled_none_seen():
    cfg = SumoConfig(
        layouts=("grid3x2",),
        warmup_s=40.0,
        scenarios_per_simulation=3,
        red_light_runner_fraction=0.0,
        solid_line_crosser_fraction=0.0,
    )
    result = simulate(1, cfg)
    assert result.counts["runners"] == result.counts["crossers"] == 0
    assert result.counts["faced_red"] > 0 and result.counts["entered_solid"] > 0
    for s in [s for s in result.scenarios if isinstance(s, Scenario)]:
        for k in ("red_light_runner", "solid_line_crosser"):
            assert not s.track_labels[k].any()
        assert not any(steps.any() for steps in s.violations.values())


PEDESTRIANS = replace(SMALL, pedestrian_rate=0.05)  # persons per second per junction: 0.3/s on grid3x2


def test_pedestrians_walk_on_sidewalks_and_are_neighbours_only():
    """With pedestrians the layout has sidewalks (pedestrians only, not in the lane graph) and crossings (the
    lane graph's crosswalks, drawn on the input raster). Pedestrians are in most scenarios (simulation 1: 49
    in 18 scenarios, 15 with any; at least 30 and 12 asserted), typed PEDESTRIAN, never the SDV, at walking
    speeds (SUMO's ~1.4 m/s, at most 2.5 asserted); in the samples they are neighbours, never a sampled actor
    (as AV2's pedestrians); the simulation is bit for bit repeatable."""
    ng = load_network("grid3x2", sidewalks=True)
    sidewalks = [lane for lane in ng.network.lanes.values() if lane.allow == frozenset({"pedestrian"})]
    assert sidewalks and not any(lane.id in ng.lane_ids for lane in sidewalks)
    assert len(ng.graph.crosswalks) == 24  # 4 per junction, the priority junction's included
    simulate.cache_clear()
    scenarios = simulate(1, PEDESTRIANS).scenarios
    simulate.cache_clear()
    assert all(_same(a, b) for a, b in zip(scenarios, simulate(1, PEDESTRIANS).scenarios, strict=True))
    walking = [s.actor_types == ActorType.PEDESTRIAN for s in scenarios]
    assert sum(int(p.sum()) for p in walking) >= 30 and sum(bool(p.any()) for p in walking) >= 12
    assert not any(p[s.sdv_index] for s, p in zip(scenarios, walking, strict=True))
    speed = np.concatenate(
        [np.linalg.norm(s.velocities[p], axis=-1)[s.valid[p]] for s, p in zip(scenarios, walking, strict=True)]
    )
    assert speed.max() <= 2.5
    neighbours = sampled = 0
    for s in scenarios:
        samples, _ = build_samples(s, SampleConfig())
        neighbours += int((samples.get(keys.NEIGHBOURS_TYPE) == ActorType.PEDESTRIAN).sum())
        sampled += int((s.actor_types[samples.get(keys.TRACK_INDEX).numpy()] == ActorType.PEDESTRIAN).sum())
    assert neighbours > 0 and sampled == 0
    s = next(s for s, p in zip(scenarios, walking, strict=True) if p.any())
    raster = input_raster(s.lane_graph, {}, s.positions[0, 50], float(s.headings[0, 50]))
    assert raster[INPUT_CHANNELS.index("crosswalks")].sum() > 0
