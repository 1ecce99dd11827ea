"""The highway-env simulator source: determinism, traffic rules and their violators, turning movements."""

from __future__ import annotations

import numpy as np
import pytest

from rl_prior.data import SimConfig, generate_scenarios, simulate
from rl_prior.data.sim.generate import SimStats, simulate_with_stats
from rl_prior.data.sim.layouts import four_way_intersection
from rl_prior.data.sim.signals import SignalController
from rl_prior.data.sim.world import TrafficConfig
from rl_prior.maps.lane_graph import MarkType, SignalState

INTERSECTION = ("four_way_intersection",)
ROAD = ("multi_lane_road",)


def _config(layouts, runners: float, crossers: float, **kw) -> SimConfig:
    traffic = TrafficConfig(red_light_runner_fraction=runners, solid_line_crosser_fraction=crossers)
    return SimConfig(layouts=layouts, traffic=traffic, **kw)


def _stats(seeds, config, min_gaps: list | None = None) -> SimStats:
    total = SimStats()
    for seed in seeds:
        scenario, stats = simulate_with_stats(seed, config)
        total = total.merge(stats)
        if min_gaps is not None:
            min_gaps.append(_min_centre_distance(scenario))
    return total


def _min_centre_distance(s) -> float:
    """The smallest distance between two vehicle centres at one step (5 m long boxes touch below 5 m)."""
    best = np.inf
    for t in range(s.num_steps):
        p = s.positions[s.valid[:, t], t]
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        best = min(best, d[np.triu_indices(len(p), 1)].min(initial=np.inf))
    return best


def test_same_seed_same_scenario():
    config = SimConfig(warmup_s=2.0, duration_s=3.0)
    a, b, c = simulate(3, config), simulate(3, config), simulate(5, config)
    for name in ("positions", "headings", "velocities", "valid", "box_sizes"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.sdv_index == b.sdv_index and a.sdv_route == b.sdv_route
    assert {k: v.tolist() for k, v in a.signal_states.items()} == {k: v.tolist() for k, v in b.signal_states.items()}
    assert a.positions.shape != c.positions.shape or not np.array_equal(a.positions, c.positions)


def test_signal_cycle():
    """Each phase: green, then 3 s yellow, then 1.5 s all red; one phase green at a time."""
    layout = four_way_intersection()
    ctl = SignalController(layout.phases, list(layout.signals), offset_s=0.0)
    assert ctl.cycle_s == pytest.approx(10 + 6 + 10 + 6 + 4 * 4.5)
    assert ctl.states(0.0)[0] is SignalState.GREEN and ctl.states(0.0)[4] is SignalState.GREEN
    assert ctl.states(0.0)[1] is SignalState.RED
    assert ctl.states(10.5)[0] is SignalState.YELLOW and ctl.states(13.5)[0] is SignalState.RED
    assert ctl.states(14.6)[1] is SignalState.GREEN and ctl.states(ctl.cycle_s + 0.1)[0] is SignalState.GREEN
    for t in np.arange(0.0, ctl.cycle_s, 0.1):
        green = [sig for sig, st in ctl.states(t).items() if st is not SignalState.RED]
        assert len(green) in (0, 2)  # the two opposing approaches of one phase, or all red


def test_export_holds_signals_markings_and_a_routed_sdv():
    s = simulate(0, SimConfig(layouts=INTERSECTION, warmup_s=2.0, duration_s=3.0))
    g = s.lane_graph
    assert s.source == "highway_env" and s.num_steps == 30 and s.dt == 0.1
    assert len(g.signals) == 8 and set(s.signal_states) == set(g.signals)
    governed = {lane for sig in g.signals.values() for lane in sig.governed_lanes}
    assert len(governed) == 4 * 4 and all(g.segments[lane].is_intersection for lane in governed)
    marks = {m for seg in g.segments.values() for m in (seg.left_mark, seg.right_mark)}
    assert {MarkType.DASHED_WHITE, MarkType.SOLID_WHITE, MarkType.DOUBLE_SOLID_YELLOW} <= marks
    # successors continue where a lane ends
    for seg in g.segments.values():
        for nxt in seg.successors:
            np.testing.assert_allclose(g.segments[nxt].centerline[0], seg.centerline[-1], atol=1e-6)
    # the SDV route is a connected path (each lane follows the previous one or is beside it) through the box
    route = s.sdv_route
    for a, b in zip(route, route[1:], strict=False):
        seg = g.segments[a]
        assert b in seg.successors or b in (seg.left_neighbor, seg.right_neighbor)
    assert any(g.segments[lane].is_intersection for lane in route)
    road = simulate(1, SimConfig(layouts=ROAD, warmup_s=1.0, duration_s=1.0)).lane_graph
    dividers = [seg.right_mark for seg in road.segments.values() if seg.right_neighbor is not None]
    assert MarkType.SOLID_WHITE in dividers and MarkType.DASHED_WHITE in dividers


def test_compliant_traffic_obeys_red_lights_and_solid_lines():
    """No violators: vehicles face red lights and solid sections but never run a red or cross a solid line,
    never collide; left, straight and right turns all occur."""
    gaps: list[float] = []
    st = _stats([0, 2], _config(INTERSECTION, 0.0, 0.0, duration_s=20.0), gaps).merge(
        _stats([1], _config(ROAD, 0.0, 0.0, duration_s=10.0), gaps)
    )
    assert min(gaps) > 3.0  # no two vehicles ever overlap (IDM gaps, MOBIL safety)
    assert st.red_near >= 5 and st.solid_sections >= 30  # the rules were exercised
    assert st.red_entries_by_compliant == 0
    assert st.solid_crossings_by_compliant == 0
    assert min(st.movements[m] for m in ("left", "straight", "right")) > 0


def test_violators_break_the_rules():
    """All vehicles violators: most runners facing a red run it (intersection), and most crossers entering a
    solid section cross it (free-flowing road: queues at an intersection keep crossers in lane). Measured
    13/15 and 13/13; misses: a runner waits for a clear intersection box and the light turns green first, no
    gap opens for a crosser before the section ends."""
    st = _stats([0, 2, 4], _config(INTERSECTION, 1.0, 0.0, duration_s=20.0)).merge(
        _stats([1], _config(ROAD, 1.0, 1.0, duration_s=10.0))
    )
    assert st.red_faced_by_runners >= 10 and st.solid_sections_by_crossers >= 10
    assert st.red_entries_by_runners / st.red_faced_by_runners >= 0.8
    assert st.solid_crossings_by_crossers / st.solid_sections_by_crossers >= 0.8


@pytest.mark.slow
def test_violation_rates_match_the_configured_fractions():
    """Configured fractions 0.3 (red-light runners) and 0.3 (solid-line crossers). Measured: runs per red
    faced (the first arrival of each red stretch per lane, see ``SimStats``) at the intersection, and
    crossings per solid section entered on the free-flowing multi-lane road (intersection queues stop
    crossers from changing lane). Both match within 3 binomial standard errors, allowing the violators' own
    miss rate (up to 15 % for crossers, see test_violators_break_the_rules).
    Measured: 0.31 (24/77) and 0.29 (51/173)."""
    p = 0.3
    red = _stats(range(0, 24, 2), _config(INTERSECTION, p, 0.0, duration_s=60.0))
    solid = _stats(range(1, 8, 2), _config(ROAD, 0.0, p, duration_s=30.0))
    for violations, n in (
        (red.red_entries_by_runners, red.red_faced),
        (solid.solid_crossings_by_crossers, solid.solid_sections),
    ):
        assert n >= 70
        rate, se = violations / n, np.sqrt(p * (1 - p) / n)
        assert p * 0.85 - 3 * se <= rate <= p + 3 * se, (violations, n)
    assert red.red_entries_by_compliant == 0 and solid.solid_crossings_by_compliant == 0


@pytest.mark.slow
def test_parallel_generation_equals_sequential():
    config = SimConfig(warmup_s=2.0, duration_s=2.0)
    par = generate_scenarios([0, 1, 2], config, workers=2)
    seq = generate_scenarios([0, 1, 2], config, workers=1)
    for a, b in zip(par, seq, strict=True):
        np.testing.assert_array_equal(a.positions, b.positions)
        assert a.scenario_id == b.scenario_id
