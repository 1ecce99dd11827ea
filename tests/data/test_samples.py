"""Per-actor samples: frames, neighbours, prediction times, action labels on hand-made tracks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rl_prior import keys
from rl_prior.actions import Action
from rl_prior.data import (
    ActorType,
    PriorMasks,
    SampleConfig,
    Scenario,
    build_samples,
    load_av2_forecasting,
    prediction_times,
)
from rl_prior.data.sumo import SumoConfig, load_scenario
from rl_prior.geometry import actor_to_world, world_to_actor
from rl_prior.grid import lookup_mask
from rl_prior.maps.lane_graph import LaneGraph, LaneSegment, SignalState
from rl_prior.maps.raster import INPUT_CHANNELS

VAL = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
TEST = "0a0af725-fbc3-41de-b969-3be718f694e2"


# The masks and raster are not under test here: empty ones keep these tests fast (the map priors have their
# own tests; test_samples_with_map_priors covers the wiring).
def empty_priors(graph, signal_states, sdv, sdv_future, grid):
    empty = np.zeros(grid.shape, dtype=bool)
    return lambda actor: PriorMasks(reachable=empty, route=empty)


def empty_raster(graph, signal_states, actor, grid):
    return np.zeros((1, *grid.shape), dtype=np.float32)


PRODUCERS = {"prior_factory": empty_priors, "raster_fn": empty_raster}


@pytest.fixture(scope="module")
def val_scenario(av2_root):
    return load_av2_forecasting(av2_root / "forecasting" / VAL)


@pytest.mark.av2
def test_prediction_times(val_scenario, av2_root):
    assert prediction_times(val_scenario, SampleConfig()) == [19, 29, 39, 49, 59]
    assert prediction_times(val_scenario, SampleConfig(prediction_stride_s=2.0)) == [29, 49]
    test = load_av2_forecasting(av2_root / "forecasting" / TEST)
    assert prediction_times(test, SampleConfig()) == []
    assert prediction_times(test, SampleConfig(), mode="inference") == [49]
    td, counts = build_samples(test, **PRODUCERS)
    assert td is None and counts.skipped_no_future == 1
    td, counts = build_samples(test, mode="inference", **PRODUCERS)
    assert counts.samples == td.batch_size[0] > 0
    assert (td[keys.TIME_INDEX] == 49).all() and not td[keys.FUTURE_VALID][:, 1:].any()


@pytest.mark.av2
def test_actor_frame_round_trip(val_scenario):
    s, config = val_scenario, SampleConfig()
    td, counts = build_samples(s, config, scenario_index=7, **PRODUCERS)
    b = td.batch_size[0]
    assert b == counts.samples > 50 and (td[keys.SCENARIO_INDEX] == 7).all()
    rows, t0 = td[keys.TRACK_INDEX].numpy(), td[keys.TIME_INDEX].numpy()
    assert np.isin(s.actor_types[rows], [ActorType.VEHICLE, ActorType.BUS, ActorType.MOTORCYCLIST]).all()
    pose = td[keys.WORLD_POSE].numpy()
    np.testing.assert_array_equal(pose[:, :2], s.positions[rows, t0])
    np.testing.assert_array_equal(pose[:, 2], s.headings[rows, t0])
    # the future, back in the world frame, is the logged track at 0.5 s steps
    steps = t0[:, None] + 5 * np.arange(config.num_waypoints)
    valid = td[keys.FUTURE_VALID].numpy()
    np.testing.assert_array_equal(valid, s.valid[rows[:, None], steps])
    world = actor_to_world(td[keys.FUTURE].double().numpy(), pose[:, None])
    np.testing.assert_allclose(world[valid], s.positions[rows[:, None], steps][valid], atol=1e-3)
    # the history ends at the actor's own origin, heading along +x
    history = td[keys.HISTORY].numpy()
    np.testing.assert_allclose(history[:, -1, :4], np.tile([0.0, 0.0, 1.0, 0.0], (b, 1)), atol=1e-6)
    hist_steps = t0[:, None] - np.arange(10, -1, -1)
    hist_world = actor_to_world(history[..., :2].astype(np.float64), pose[:, None])
    hv = td[keys.HISTORY_VALID].numpy()
    np.testing.assert_allclose(hist_world[hv], s.positions[rows[:, None], hist_steps][hv], atol=1e-3)
    # neighbours: nearest first, within the radius, at their logged positions
    nb = td[keys.NEIGHBOURS].numpy()
    nb_now = td[keys.NEIGHBOURS_VALID].numpy()[:, :, -1]
    dist = np.where(nb_now, np.linalg.norm(nb[:, :, -1, :2], axis=-1), np.inf)
    np.testing.assert_array_equal(np.sort(dist, axis=1), dist)
    assert (dist[nb_now] <= config.neighbour_radius_m + 1e-4).all() and nb_now.any(1).mean() > 0.9
    assert (td[keys.NEIGHBOURS_TYPE].numpy()[~nb_now] == -1).all()


def _scenario(tracks: list[tuple[np.ndarray, np.ndarray]], valid: np.ndarray | None = None) -> Scenario:
    a, t = len(tracks), len(tracks[0][0])
    positions = np.stack([p for p, _ in tracks])
    headings = np.stack([h for _, h in tracks])
    velocities = np.gradient(positions, 0.1, axis=1)
    lane = LaneSegment(
        0,
        np.array([[-100.0, 0.0], [100.0, 0.0]]),
        np.array([[-100.0, 2.0], [100.0, 2.0]]),
        np.array([[-100.0, -2.0], [100.0, -2.0]]),
    )
    return Scenario(
        scenario_id="hand-made",
        source="test",
        city="",
        dt=0.1,
        track_ids=[str(i) for i in range(a)],
        actor_types=np.zeros(a, dtype=np.int8),
        positions=positions,
        headings=headings,
        velocities=velocities,
        box_sizes=np.tile([4.5, 2.0], (a, 1)),
        valid=np.ones((a, t), bool) if valid is None else valid,
        sdv_index=0,
        lane_graph=LaneGraph({0: lane}),
        observed_steps=50,
    )


def _arc(radius: float, speed: float, sign: float, t: np.ndarray, start: float) -> tuple[np.ndarray, np.ndarray]:
    """Straight along +x until ``start`` s, then a circle of ``radius`` turning left (+1) or right (-1)."""
    s = speed * np.clip(t - start, 0, None)
    phi = s / radius
    x = np.where(t < start, speed * (t - start), radius * np.sin(phi))
    y = np.where(t < start, 0.0, sign * radius * (1 - np.cos(phi)))
    return np.stack([x, y], -1), sign * phi


def test_action_labels_on_hand_made_tracks():
    t = np.arange(110) * 0.1
    zero = np.zeros_like(t)
    straight = (np.stack([10 * t, zero], -1), zero)
    left = _arc(20.0, 8.0, +1.0, t, 4.9)  # from the prediction time (4.9 s) on: 40 m of a 20 m circle
    right = _arc(20.0, 8.0, -1.0, t, 4.9)
    parked = (np.stack([zero + 5, zero + 7], -1), zero + 1.0)
    creeping = (np.stack([0.15 * t, zero], -1), zero)  # 0.75 m in 5 s
    change = 3.5 / (1 + np.exp(-(t - 7.0) * 3))  # a lane change to the left: the heading barely turns
    lane_change = (np.stack([10 * t, change], -1), np.arctan2(np.gradient(change, t), 10.0))
    gentle = _arc(200.0, 10.0, +1.0, t, 4.9)  # a 14 degree bend: still straight
    short = (np.stack([10 * t, zero], -1), zero)
    valid = np.ones((8, 110), bool)
    valid[7, 60:] = False  # only 1.1 s of future logged
    s = _scenario([straight, left, right, parked, creeping, lane_change, gentle, short], valid)
    td, _ = build_samples(s, SampleConfig(prediction_stride_s=100.0), **PRODUCERS)  # one time: step 49
    assert (td[keys.TIME_INDEX] == 49).all()
    labels = dict(zip(td[keys.TRACK_INDEX].tolist(), td[keys.ACTION_LABEL].tolist(), strict=True))
    assert labels == {
        0: Action.STRAIGHT,
        1: Action.LEFT,
        2: Action.RIGHT,
        3: Action.STATIONARY,
        4: Action.STATIONARY,
        5: Action.STRAIGHT,
        6: Action.STRAIGHT,
        7: Action.UNKNOWN,
    }
    # the left turn, in the actor frame, ends up ahead and to the left
    left_future = td[keys.FUTURE][td[keys.TRACK_INDEX] == 1][0]
    assert left_future[-1, 0] > 10 and left_future[-1, 1] > 10
    assert td[keys.FUTURE].dtype == torch.float32 and td[keys.FUTURE_VALID][7, 2] and not td[keys.FUTURE_VALID][7, 3]


def test_eligibility_needs_history():
    t = np.arange(110) * 0.1
    track = (np.stack([10 * t, 0 * t], -1), 0 * t)
    valid = np.ones((2, 110), bool)
    valid[1, :46] = False  # 4 history steps before step 49: fewer than min_history_steps = 5
    td, _ = build_samples(_scenario([track, track], valid), SampleConfig(prediction_stride_s=100.0), **PRODUCERS)
    assert td[keys.TRACK_INDEX].tolist() == [0]


@pytest.mark.av2
def test_samples_with_map_priors(av2_root):
    """The default producers (rl_prior.maps) wired in, on both AV2 scenarios with a future: moving actors
    stand in and drive into their reachable lanes, the SDV's logged future lies on its route (measured
    1.0 / 0.75, 1.0 / 0.75, 0.96 / 0.78: the thresholds check the frames, the map-prior tests the priors)."""
    config = SampleConfig()
    for sid in (VAL, "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca"):
        s = load_av2_forecasting(av2_root / "forecasting" / sid)
        td, _ = build_samples(s, config)
        assert td[keys.RASTER].shape[1:] == (len(INPUT_CHANNELS), *config.grid.shape)
        assert td[keys.RASTER].dtype == torch.float16
        moving = torch.linalg.vector_norm(td[keys.FUTURE][:, -1], dim=-1) > 5.0
        inside, _ = lookup_mask(td[keys.REACHABLE_MASK], td[keys.FUTURE], config.grid)
        valid = td[keys.FUTURE_VALID]
        assert moving.sum() >= 5
        assert inside[moving, 0].float().mean() >= 0.7
        assert inside[moving][valid[moving]].float().mean() >= 0.7
        sdv = td[keys.TRACK_INDEX] == s.sdv_index
        on_route, _ = lookup_mask(td[keys.ROUTE_MASK][sdv], td[keys.FUTURE][sdv], config.grid)
        assert on_route[valid[sdv]].float().mean() >= 0.7


SMALL_SUMO = SumoConfig(layouts=("grid3x2",), warmup_s=30.0, scenarios_per_simulation=2, sdvs_per_window=2)


def test_simulated_red_lights_reach_the_priors():
    """Simulator (SUMO) signals -> lane graph -> map priors: for every vehicle whose lane meets a stop line up to
    8 m ahead, the lane just past the line is unreachable at red and reachable at green."""
    config = SampleConfig(prediction_stride_s=100.0, min_history_steps=1)
    seen = {SignalState.RED: [], SignalState.GREEN: []}
    for n in range(12):  # three short simulations
        s = load_scenario(n, SMALL_SUMO)
        td, _ = build_samples(s, config)
        states = s.signal_states_at(int(td[keys.TIME_INDEX][0]))
        pose = td[keys.WORLD_POSE].numpy()
        for sig_id, sig in s.lane_graph.signals.items():
            for lane in sig.governed_lanes:
                line = s.lane_graph.segments[lane].centerline
                rel = world_to_actor(line[0][None], pose)  # the stop line in every actor's frame
                for b in np.flatnonzero((rel[:, 0] > 0) & (rel[:, 0] < 8) & (np.abs(rel[:, 1]) < 1.0)):
                    ahead = line[0] + 2.0 * (line[1] - line[0]) / np.linalg.norm(line[1] - line[0])  # 2 m past
                    past = torch.tensor(world_to_actor(ahead, pose[b]), dtype=torch.float32).reshape(1, 1, 2)
                    inside, _ = lookup_mask(td[keys.REACHABLE_MASK][b : b + 1], past, config.grid)
                    if states[sig_id] in seen:
                        seen[states[sig_id]].append(bool(inside))
    assert len(seen[SignalState.RED]) >= 5 and len(seen[SignalState.GREEN]) >= 3
    assert not any(seen[SignalState.RED]) and all(seen[SignalState.GREEN])


def test_distance_fields_are_stored_when_asked():
    """The relaxed priors' fields: zero inside the reachable lanes, growing outside; the centerline field is
    zero somewhere near the actor's own lane centre."""
    scenario = load_scenario(3, SMALL_SUMO)
    td, _ = build_samples(scenario, SampleConfig(distance_fields=True, prediction_stride_s=4.0))
    reach = td.get(keys.REACHABLE_MASK)
    field = td.get(keys.REACHABLE_DISTANCE).float()
    assert (field[reach] == 0).all() and (field[~reach] > 0).all()
    centre = td.get(keys.CENTERLINE_DISTANCE).float()
    assert torch.isfinite(centre).all() and (centre.flatten(1).amin(1) < 0.5).all()
    assert keys.REACHABLE_DISTANCE not in build_samples(scenario, SampleConfig(prediction_stride_s=4.0))[0].keys(True)
