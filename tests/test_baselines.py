"""The baseline forecasters (``rl_prior.baselines``) and the lane path they follow (``rl_prior.maps.lane_path``):
closed-form cases on hand-made maps through the real sample builder, and the real AV2 samples."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from rl_prior import keys
from rl_prior.actions import Action
from rl_prior.baselines import (
    constant_velocity,
    evaluate_baselines,
    lane_constant_velocity,
    lane_path_fallback,
    points_along,
)
from rl_prior.data import (
    SampleConfig,
    Scenario,
    build_samples,
    find_av2_sensor_logs,
    load_av2_forecasting,
    load_av2_sensor_log,
)
from rl_prior.maps.lane_graph import LaneGraph, LaneSegment
from rl_prior.metrics import ForecastMetrics

DT = 0.1
CONFIG = SampleConfig(prediction_stride_s=100.0)  # one prediction time per scenario: step 49
RADIUS = 25.0  # the left turn's radius, metres
SPEED = 8.0  # m/s


def _segment(lane_id: int, centre: np.ndarray, successors=(), width: float = 3.5) -> LaneSegment:
    d = np.gradient(centre, axis=0)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    normal = np.stack([-d[:, 1], d[:, 0]], -1) * width / 2
    return LaneSegment(lane_id, centre, centre + normal, centre - normal, successors=tuple(successors))


def junction() -> LaneGraph:
    """Lane 1 along +x from x=-100 to 0, then two successors: lane 2 straight on to x=100, lane 3 a left turn
    (a quarter circle of ``RADIUS`` centred at (0, RADIUS)) followed by lane 4 north along x=RADIUS."""
    x = np.linspace(-100, 0, 21)
    phi = np.linspace(0, np.pi / 2, 41)
    return LaneGraph(
        {
            1: _segment(1, np.stack([x, 0 * x], -1), successors=(2, 3)),
            2: _segment(2, np.stack([x + 100, 0 * x], -1)),
            3: _segment(3, np.stack([RADIUS * np.sin(phi), RADIUS * (1 - np.cos(phi))], -1), successors=(4,)),
            4: _segment(4, np.stack([0 * x + RADIUS, x + 100 + RADIUS], -1)),
        }
    )


def _along_junction(s: np.ndarray, turn: bool) -> tuple[np.ndarray, np.ndarray]:
    """World positions and headings at arc length ``s`` from x=0 (negative: on lane 1), turning or not."""
    if not turn:
        return np.stack([s, 0 * s], -1), 0 * s
    phi = np.clip(s, 0, None) / RADIUS
    arc = np.stack([RADIUS * np.sin(phi), RADIUS * (1 - np.cos(phi))], -1)
    north = np.stack([0 * s + RADIUS, RADIUS + s - RADIUS * np.pi / 2], -1)
    pos = np.where((s < 0)[:, None], np.stack([s, 0 * s], -1), np.where((phi > np.pi / 2)[:, None], north, arc))
    return pos, np.clip(phi, 0, np.pi / 2)


def scenario(tracks: list[tuple[np.ndarray, np.ndarray]], graph: LaneGraph) -> Scenario:
    """Tracks ``(positions [T, 2], headings [T])`` every ``DT``; track 0 is the SDV."""
    positions = np.stack([p for p, _ in tracks])
    a, t = positions.shape[:2]
    return Scenario(
        scenario_id="hand-made",
        source="test",
        city="",
        dt=DT,
        track_ids=[str(i) for i in range(a)],
        actor_types=np.zeros(a, dtype=np.int8),
        positions=positions,
        headings=np.stack([h for _, h in tracks]),
        velocities=np.gradient(positions, DT, axis=1),
        box_sizes=np.tile([4.5, 2.0], (a, 1)),
        valid=np.ones((a, t), bool),
        sdv_index=0,
        lane_graph=graph,
        observed_steps=50,
    )


def junction_samples() -> TensorDict:
    """Actor 0 drives straight through the junction; actor 1 takes the left turn and is 10 m into it at the
    prediction time (step 49); actor 2 is 30 m off the map (no lane); all at ``SPEED``."""
    t = np.arange(110) * DT
    s = SPEED * (t - 4.9)  # at the prediction time actors 0 and 2 are at x=0
    straight = _along_junction(s, turn=False)
    turning = _along_junction(s + 10.0, turn=True)
    off_map = (straight[0] + np.array([0.0, -30.0]), straight[1])
    td, counts = build_samples(scenario([straight, turning, off_map], junction()), CONFIG)
    assert counts.no_lane_path == 1
    return td


def ade(trajectory: torch.Tensor, batch: TensorDict) -> torch.Tensor:
    d = torch.linalg.vector_norm(trajectory - batch.get(keys.FUTURE), dim=-1)
    return (d * batch.get(keys.FUTURE_VALID)).sum(-1) / batch.get(keys.FUTURE_VALID).sum(-1)


def test_constant_velocity_is_exact_on_a_straight_constant_speed_drive() -> None:
    """Built from a logged straight drive at constant speed by the real sample builder: the ADE through the
    metrics is 0 (to float32 rounding) and the point-forecast ADE is the same."""
    td = junction_samples()[:1]
    metrics = ForecastMetrics(CONFIG.grid)
    cv = constant_velocity(td)
    metrics.update(cv[None], None, td, point=cv)
    result = metrics.compute()
    assert result["count/mean_ade/straight"] == 1
    assert result["mean_ade/straight"] == pytest.approx(0.0, abs=1e-4)
    assert result["point_ade/straight"] == result["min_ade/straight"] == result["mean_ade/straight"]
    # on the straight drive the lane path is the lane itself: the lane baseline is exact too
    assert ade(lane_constant_velocity(td), td).item() == pytest.approx(0.0, abs=1e-3)


def test_lane_baseline_follows_the_curve() -> None:
    """The turning actor: constant velocity leaves the curve (the truth turns 90 degrees), the lane baseline
    picks the turning successor (its yaw rate says so) and stays on it: measured ADE 0.008 m vs 10.5 m."""
    td = junction_samples()[1:2]
    assert int(td.get(keys.ACTION_LABEL)) == int(Action.LEFT)
    cv, lane = ade(constant_velocity(td), td).item(), ade(lane_constant_velocity(td), td).item()
    assert cv > 5.0
    assert lane < 0.1 * cv


def test_lane_path_picks_the_straight_successor_for_a_straight_actor() -> None:
    """At the junction, the straight actor's path continues along lane 2 (y = 0), not into the left turn."""
    path = junction_samples()[0].get(keys.LANE_PATH)
    assert path[:, 1].abs().max() < 1e-3 and path[-1, 0] > SPEED * 5.0


def test_fallback_without_a_lane_is_constant_velocity_and_counted() -> None:
    td = junction_samples()
    fallback = lane_path_fallback(td)
    assert fallback.tolist() == [False, False, True]
    assert td.get(keys.LANE_PATH)[2].abs().max() == 0  # NaN-free, zeros
    torch.testing.assert_close(lane_constant_velocity(td)[2], constant_velocity(td)[2], rtol=0, atol=0)
    results = evaluate_baselines(td, torch.arange(3), CONFIG.grid)
    assert results["lane_constant_velocity"]["count/lane_path_fallback"] == 1
    assert "count/lane_path_fallback" not in results["constant_velocity"]
    for name in ("constant_velocity", "lane_constant_velocity"):
        assert results[name]["count/mean_ade/all"] == 3


def test_points_along_interpolates_and_extends() -> None:
    path = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 2.0]]])  # a repeated point: zero-length
    s = torch.tensor([[0.0, 0.5, 1.0, 2.0, 3.0, 5.0]])
    expected = torch.tensor([[[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.0, 1.0], [1.0, 2.0], [1.0, 4.0]]])
    torch.testing.assert_close(points_along(path, s), expected)


def test_baselines_need_the_lane_path_and_a_horizon() -> None:
    td = TensorDict({keys.HISTORY: torch.zeros(2, 3, 8)}, batch_size=[2])
    with pytest.raises(KeyError, match="num_waypoints"):
        constant_velocity(td)
    assert constant_velocity(td, num_waypoints=4).shape == (2, 4, 2)
    with pytest.raises(KeyError, match="lane_path"):
        lane_constant_velocity(td, num_waypoints=4)


@pytest.mark.av2
def test_lane_baseline_beats_constant_velocity_on_real_turning_actors(av2_root) -> None:
    """The AV2 samples with a future (the forecasting scenarios every 1 s, the sensor logs every 2 s): on the
    turning actors (left and right labels together) the lane baseline's mean ADE is lower than constant
    velocity's, and on straight actors within 10 % of it. Measured: turning 3.29 vs 3.64 m (left 3.83 vs
    4.55, right 2.63 vs 2.53), straight 2.31 vs 2.31 m, over 29 turning and 167 straight sensor-log actors."""
    parts = []
    for path in sorted((av2_root / "forecasting").iterdir()):
        s = load_av2_forecasting(path)
        if s.has_future:
            parts.append(build_samples(s, SampleConfig(prediction_stride_s=1.0), scenario_index=len(parts))[0])
    for path in find_av2_sensor_logs(av2_root):
        s = load_av2_sensor_log(path)
        parts.append(build_samples(s, SampleConfig(prediction_stride_s=2.0), scenario_index=len(parts))[0])
    td = torch.cat(parts)
    results = evaluate_baselines(td, torch.arange(td.batch_size[0]), CONFIG.grid)
    cv, lane = results["constant_velocity"], results["lane_constant_velocity"]
    turning = {c: (cv[f"mean_ade/{c}"], lane[f"mean_ade/{c}"], cv[f"count/mean_ade/{c}"]) for c in ("left", "right")}
    message = f"(cv, lane, n) turning {turning}; straight {cv['mean_ade/straight']}, {lane['mean_ade/straight']}"
    n_turn = sum(n for _, _, n in turning.values())
    assert n_turn >= 20, message
    cv_turn = sum(c * n for c, _, n in turning.values()) / n_turn
    lane_turn = sum(v * n for _, v, n in turning.values()) / n_turn
    assert lane_turn < cv_turn, message
    assert lane["mean_ade/straight"] < 1.1 * cv["mean_ade/straight"], message
    assert 0 < lane["count/lane_path_fallback"] < td.batch_size[0]


@pytest.mark.slow
def test_unimodal_config_trains_and_the_run_reports_the_baselines(tmp_path) -> None:
    """``experiment=spagnn_unimodal`` (K = 1): the MTP loss falls (measured 32.5 -> 24.4 in 30 steps: the one
    mode starts on the lane-following forecast, so the first loss is already far below a free model's, and
    below the constant-velocity anchor's 73.6),
    and the run evaluates the baselines on the same held-out actors as the trained row; ``rl-prior evaluate``
    prints them."""
    from test_training import config

    from rl_prior.evaluate import main as evaluate_main
    from rl_prior.training.loop import train

    run = tmp_path / "run"
    result = train(config(run, str(tmp_path / "cache"), "experiment=spagnn_unimodal", "optim.steps=30", "log_every=5"))
    assert result.history[-1]["loss"] < 0.85 * result.history[0]["loss"]
    assert set(result.baselines) == {"constant_velocity", "lane_constant_velocity"}
    for name, row in result.baselines.items():
        assert row["count/mean_ade/all"] == result.metrics["count/mean_ade/all"], name
        assert row["mean_ade/all"] == row["min_ade/all"] == row["point_ade/all"], name
    assert evaluate_main([str(run), "--figures", "0", "--out", str(tmp_path / "table")]) == 0
    table = (tmp_path / "table" / "forecasting.md").read_text()
    rows = (f"spagnn_unimodal ({run})", "constant_velocity", "lane_constant_velocity")  # runs, then baselines
    assert all(f"| {name} |" in table for name in rows)
