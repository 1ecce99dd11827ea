"""The fast vehicles' speed change in context (rl_prior.data.speed_context): hand-built tracks whose change,
leader, junction distance and red light ahead are known, the named context selections, the benchmark's
table, and the real AV2 sensor logs."""

from __future__ import annotations

import numpy as np
import pytest

from rl_prior.data import ScenarioSource, load_all
from rl_prior.data.scenario import SIGNAL_CODE
from rl_prior.data.speed_context import (
    LEADER_STRAIGHT,
    LEADER_TURNS,
    NO_LEADER,
    context_masks,
    speed_change_contexts,
)
from rl_prior.maps.lane_graph import SignalState
from tests.benchmark_scripts import load_script
from tests.hand_maps import four_way_intersection, straight_road
from tests.test_traffic_stats import PREDICTION_TIMES, TIMES, T, scenario

T0 = np.array([19, 29, 39, 49, 59])  # the prediction times of a 110-step track


def test_change_and_leader_on_a_straight_road():
    # a follower at 10 m/s 30 m behind a leader braking at 0.5 m/s^2 from 12 m/s; a slow car far ahead
    follower = np.stack([10.0 * TIMES, np.zeros(T)], -1)
    lead_speed = 12.0 - 0.5 * TIMES
    leader = np.stack([30.0 + 12.0 * TIMES - 0.25 * TIMES**2, np.zeros(T)], -1)
    slow = np.stack([250.0 + 5.0 * TIMES, np.zeros(T)], -1)
    speeds = np.stack([np.full(T, 10.0), lead_speed, np.full(T, 5.0)])
    s = scenario(np.stack([follower, leader, slow]), np.zeros((3, T)), speeds, straight_road(40))
    c = speed_change_contexts([s])
    assert set(c.track.tolist()) == {0, 1}  # the slow car is under 9 m/s
    f, lead = c.track == 0, c.track == 1
    np.testing.assert_array_equal(c.step[f], T0)
    np.testing.assert_allclose(c.change[f], 0.0)
    np.testing.assert_allclose(c.change[lead], -0.5 * 5.0)  # 5 s at -0.5 m/s^2
    np.testing.assert_allclose(c.speed[lead], 12.0 - 0.5 * T0 * 0.1)
    assert (c.leader[f] == LEADER_STRAIGHT).all() and (c.leader[lead] == NO_LEADER).all()  # 30 m+ gap < 60
    assert c.straight.all() and not c.red_ahead.any()
    # 400 m of road ending on the map's edge: the junction range (250 m) is reached first, censored there
    np.testing.assert_allclose(c.junction_m, 250.0)
    assert (speed_change_contexts([s], range_m=20.0).leader == NO_LEADER).all()  # the leader beyond 20 m
    with pytest.raises(ValueError, match="range_m"):
        speed_change_contexts([s], range_m=0.0)


@pytest.mark.parametrize("state", [SignalState.RED, SignalState.GREEN])
def test_red_ahead_junction_distance_and_a_turning_leader(state):
    graph, _ = four_way_intersection({})
    # from the west at 9.5 m/s, on approach 1 (x from -60 to -10, y = -1.75) at every prediction time
    x = -60.0 + 9.5 * (TIMES - 1.9)
    follower = np.stack([x, np.full(T, -1.75)], -1)
    # 20 m ahead, heading along the lane until 6 s, then turning left by 90 degrees over 1 s
    leader = follower + [20.0, 0.0]
    lead_heading = np.clip(TIMES - 6.0, 0.0, 1.0) * np.pi / 2
    signals = {k: np.full(T, SIGNAL_CODE[state if k == 0 else SignalState.GREEN], dtype=np.int8) for k in range(4)}
    speeds = np.stack([np.full(T, 9.5), np.full(T, 5.0)])  # the leader is slow: not an actor-sample here
    headings = np.stack([np.zeros(T), lead_heading])
    s = scenario(np.stack([follower, leader]), headings, speeds, graph, signal_states=signals)
    c = speed_change_contexts([s])
    assert c.track.tolist() == [0] * PREDICTION_TIMES
    np.testing.assert_allclose(c.junction_m, -10.0 - x[T0], atol=1e-6)  # to the approach's end at x = -10
    assert (c.red_ahead == (state == SignalState.RED)).all()  # the connectors are within 60 m ahead
    assert (c.leader == LEADER_TURNS).all()
    masks = context_masks(c)
    assert masks["straight, red ahead"].sum() == (PREDICTION_TIMES if state == SignalState.RED else 0)
    assert masks["straight, no red, leader turns"].sum() == (0 if state == SignalState.RED else PREDICTION_TIMES)
    # 9.4, 4.4, 14.9 ... m to the junction: each in its distance bin, every entry in exactly one bin
    bins = [k for k in masks if k.startswith("straight, junction")]
    assert (sum(masks[k].astype(int) for k in bins) == 1).all()


@pytest.mark.av2
def test_benchmark_table_cells(av2_root):
    script = load_script("speed_change_context")
    scenes, _ = load_all(ScenarioSource(kind="av2_sensor", root=str(av2_root)))
    c = speed_change_contexts(scenes)
    assert len(c.change) > 50 and np.isfinite(c.change).all() and (c.speed >= 9.0).all()
    assert not c.red_ahead.any()  # AV2 has no signal states
    lines = script.context_table({"av2_sensor": c})
    assert len(lines) == 2 + len(context_masks(c))
    all_row = lines[2].split("|")[2].strip()
    assert all_row.endswith(f"({len(c.change)})") and all_row.startswith(f"{c.change.mean():+.2f}")
    assert script.cell(np.array([])) == "- (0)"
