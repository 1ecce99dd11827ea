"""Closed-loop episodes in the real SUMO simulation on the small layout (``SMALL``, simulation 0: scenarios
0..17): the live simulation is the recording, the privileged floor drives without collision and bit for bit
again, a red light the SDV is made to ignore is counted, reactive followers brake for a stopping SDV while
the replayed log drives into it, and ``rl-prior drive`` runs a trained run and names bad runs."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from sumo_configs import SMALL

from rl_prior.baselines import constant_velocity
from rl_prior.data.scenario import ActorType
from rl_prior.data.sumo import SumoError, simulate
from rl_prior.data.sumo.live import LiveSimulation, scenario_start
from rl_prior.planning.closed_loop import (
    EXPERT,
    PRIVILEGED,
    START_STEP,
    DriverContext,
    EpisodeConfig,
    PlannerDriver,
    episode_route,
    intent_moves,
    run_episode,
)
from rl_prior.planning.closed_loop_metrics import episode_metrics
from rl_prior.planning.planner import PlannerConfig
from rl_prior.training.checkpoint import load_checkpoint, save_checkpoint

RED_LIGHT_SCENARIO = 11  # the SDV reaches a red light within 8 s
FOLLOWED_SCENARIO = 4  # the SDV is followed closely: braking hard, the logged follower drives into it


def scenario(n: int):  # noqa: ANN201
    return simulate(0, SMALL).scenarios[n], scenario_start(n, SMALL)


def cv(batch):  # noqa: ANN001, ANN201
    return constant_velocity(batch, 11)


def braking(ctx: DriverContext) -> np.ndarray:
    """Brake at 6 m/s^2 along the present heading to a standstill (a driver that ignores everything)."""
    now, before = ctx.history[-1], ctx.history[-2]
    i = now.index()[ctx.sdv]
    speed = float(np.linalg.norm(now.xy[i] - before.xy[before.index()[ctx.sdv]])) / 0.1
    u = np.array([np.cos(now.heading[i]), np.sin(now.heading[i])])
    xy, out = now.xy[i].copy(), []
    for _ in range(5):
        speed = max(speed - 0.6, 0.0)
        xy = xy + speed * 0.1 * u
        out.append([*xy, now.heading[i]])
    return np.array(out)


def positions(episode, ids):  # noqa: ANN001, ANN201
    return [np.array([s.xy[s.index()[v]] for v in ids if v in s.ids]) for s in episode.snapshots]


def test_the_expert_episode_is_the_recording() -> None:
    """SUMO driving the SDV, nothing moved: the live simulation replays the recorded scenario bit for bit."""
    sc, start = scenario(1)
    episode = run_episode(sc, start, SMALL, EXPERT)
    assert len(episode.snapshots) == 81 and not episode.plans
    compared = 0
    for k, snap in enumerate(episode.snapshots):
        at = snap.index()
        for r, vid in enumerate(sc.track_ids):
            if sc.valid[r, START_STEP + k]:
                np.testing.assert_allclose(snap.xy[at[vid]], sc.positions[r, START_STEP + k], atol=1e-9)
                compared += 1
    assert compared > 81 * 2  # the SDV and at least two others over the whole episode
    m = episode_metrics(episode)
    assert m["at_fault_collision"] == 0.0 and m["collision"] == 0.0 and m["red_light"] == 0.0
    assert m["progress"] > 20.0 and m["duration_s"] == pytest.approx(8.0)


def test_the_episode_route_goes_on_past_the_recording_along_sumos_route() -> None:
    """Scenario 567 of the default data, reactive (``closed_loop.episode_route``): SUMO's driver waited, so
    the recording's route is two lanes; the privileged floor drives on past them, on lanes of the SDV's SUMO
    route (which follows the recording's), and free (on the recording's alone it drove straight off its
    lanes in the turn and met a car, FRONT after 6 s)."""
    from rl_prior.data.sumo import SumoConfig, load_scenario

    cfg, n = SumoConfig(), 567
    sc, start = load_scenario(n, cfg), scenario_start(n, cfg)
    episode = run_episode(sc, start, cfg, PlannerDriver(PRIVILEGED))
    recorded = tuple(sc.sdv_route)
    assert episode.route[: len(recorded)] == recorded and len(episode.route) > len(recorded) + 10
    lanes = episode.net.lane_ids
    driven = {lanes[s.lane[s.index()[episode.sdv]]] for s in episode.snapshots if s.lane[s.index()[episode.sdv]]}
    assert driven - set(recorded) and driven <= set(episode.route), driven - set(episode.route)
    assert episode_metrics(episode)["collision"] == 0.0
    assert episode_route((3, 1), (1, 2, 3, 4)) == (3, 1, 2, 4)


def test_a_lookahead_is_the_true_future_and_leaves_the_simulation() -> None:
    _, start = scenario(2)
    with LiveSimulation(start.seed, SMALL) as sim:
        sim.run_to(start.first_step + START_STEP)
        ahead = sim.lookahead(30)
        with pytest.raises(SumoError, match="already open"):
            LiveSimulation(start.seed, SMALL)
        live = [sim.step() for _ in range(30)]
        # with vehicles placed (the non-reactive look ahead): the same placements, the same states
        vid = live[-1].ids[0]

        def nudge(j: int, snap):  # noqa: ANN001, ANN202
            i = snap.index()[vid]
            return {
                vid: (snap.xy[i] + 0.3 * np.array([np.cos(snap.heading[i]), np.sin(snap.heading[i])]), snap.heading[i])
            }

        placed = sim.lookahead(10, nudge)
        stepped, snap = [], live[-1]
        for j in range(10):
            snap = sim.step(nudge(j, snap))
            stepped.append(snap)
    assert [s.ids for s in ahead] == [s.ids for s in live]
    for a, b in zip(ahead + placed, live + stepped, strict=True):
        assert np.array_equal(a.xy, b.xy) and np.array_equal(a.speed, b.speed)
    moved = [s.xy[s.index()[vid]] for s in stepped]
    assert np.allclose(np.linalg.norm(np.diff(moved, axis=0), axis=-1), 0.3)  # placed where it was told


def test_the_privileged_look_ahead_drives_the_sdv_along_its_intent() -> None:
    """``intent_moves``: in the fork the SDV is placed on its intent (a crawl at 3 m/s along its heading
    here), headed along its displacement, then SUMO drives it on; the others' moves pass through."""
    sc, start = scenario(2)
    sdv = sc.track_ids[sc.sdv_index]
    with LiveSimulation(start.seed, SMALL) as sim:
        now = sim.run_to(start.first_step + START_STEP)
        i = now.index()[sdv]
        u = np.array([np.cos(now.heading[i]), np.sin(now.heading[i])])
        intent = now.xy[i] + 0.3 * np.arange(1, 11)[:, None] * u  # 10 steps of 0.1 s
        moves = intent_moves(sdv, intent, now.xy[i], float(now.heading[i]))
        ahead = sim.lookahead(15, moves)
    fork = np.array([s.xy[s.index()[sdv]] for s in ahead])
    assert np.allclose(fork[:10], intent, atol=1e-6)
    assert (np.linalg.norm(np.diff(fork[9:], axis=0), axis=-1) > 0.05).all()  # SUMO drives it on after it
    assert moves(0, now)[sdv][1] == pytest.approx(float(now.heading[i]))
    assert intent_moves(sdv, None, now.xy[i], 0.0, None) is None
    other = intent_moves(sdv, intent[:2], now.xy[i], 0.0, lambda j, snap: {"x": (np.zeros(2), 0.0)})
    assert set(other(1, now)) == {sdv, "x"} and set(other(2, now)) == {"x"}


def test_privileged_forecasts_drive_without_collision_bit_for_bit() -> None:
    for n in (1, 2):
        sc, start = scenario(n)
        expert = episode_metrics(run_episode(sc, start, SMALL, EXPERT))
        episode = run_episode(sc, start, SMALL, PlannerDriver(PRIVILEGED))
        m = episode_metrics(episode, expert["progress"])
        assert len(episode.plans) == 16
        assert m["collision"] == 0.0 and m["sumo_collision"] == 0.0 and m["red_light"] == 0.0
        assert m["progress_ratio"] > 0.8
    again = run_episode(sc, start, SMALL, PlannerDriver(PRIVILEGED))
    assert [s.ids for s in again.snapshots] == [s.ids for s in episode.snapshots]
    assert all(np.array_equal(a.xy, b.xy) for a, b in zip(again.snapshots, episode.snapshots, strict=True))
    other = run_episode(sc, start, SMALL, PlannerDriver(cv))  # another forecaster, the identical start
    assert np.array_equal(other.snapshots[0].xy, episode.snapshots[0].xy)
    assert not all(np.array_equal(a.xy, b.xy) for a, b in zip(other.snapshots, episode.snapshots, strict=True))


def test_a_red_light_the_sdv_ignores_is_counted() -> None:
    sc, start = scenario(RED_LIGHT_SCENARIO)
    weights = replace(PlannerConfig().weights, red_light=0.0, collision=0.0)
    forced = episode_metrics(run_episode(sc, start, SMALL, PlannerDriver(cv, PlannerConfig(weights=weights))))
    assert forced["red_light"] == 1.0 and forced["score"] == 0.0
    planned = episode_metrics(run_episode(sc, start, SMALL, PlannerDriver(cv)))
    assert planned["red_light"] == 0.0
    assert episode_metrics(run_episode(sc, start, SMALL, EXPERT))["red_light"] == 0.0


def test_reactive_followers_brake_and_the_replayed_log_rear_ends() -> None:
    sc, start = scenario(FOLLOWED_SCENARIO)
    reactive = run_episode(sc, start, SMALL, braking)
    replay = run_episode(sc, start, SMALL, braking, EpisodeConfig(reactive=False))
    assert np.array_equal(reactive.snapshots[0].xy, replay.snapshots[0].xy)
    sdv = [s.xy[s.index()[reactive.sdv]] for s in reactive.snapshots]
    assert np.linalg.norm(sdv[-1] - sdv[-11]) < 1e-9  # stopped for the last second
    assert episode_metrics(reactive)["collision"] == 0.0
    m = episode_metrics(replay)
    assert m["collision"] == 1.0 and m["at_fault_collision"] == 0.0  # hit from behind, not the SDV's fault
    assert m["collision_kind"] == "REAR" and m["collision_with"] in sc.track_ids  # a replayed follower
    # non-reactive: the scenario's other vehicles are where the log has them
    t = START_STEP + 40
    snap = replay.snapshots[40]
    moved = [
        r
        for r, v in enumerate(sc.track_ids)
        if r and sc.valid[r, t] and sc.actor_types[r] != ActorType.PEDESTRIAN and v in snap.ids
    ]
    for r in moved:
        np.testing.assert_allclose(snap.xy[snap.index()[sc.track_ids[r]]], sc.positions[r, t], atol=1e-6)


def test_drive_runs_a_trained_run_and_names_bad_runs(tiny_config, tmp_path) -> None:
    from rl_prior.drive import EXPERT_ROW, PRIVILEGED_ROW
    from rl_prior.drive import main as drive_main
    from rl_prior.training.loop import train

    torch.set_num_threads(1)
    cfg = tiny_config("experiment=mtp_only", "optim.steps=2", "evaluate=false")
    train(cfg)
    run = cfg.run_dir
    out = tmp_path / "out"
    argv = [run, "--scenarios", "2:1", "--samples", "4", "--duration", "1.5", "--out", str(out)]
    assert drive_main([*argv, "--progress-weights", "0.2"]) == 0  # a sweep of the default alone: no extra episode
    saved = json.loads((out / "closed_loop.json").read_text())
    names = [f"mtp_only ({run})", "constant_velocity", "lane_constant_velocity", EXPERT_ROW, PRIVILEGED_ROW]
    assert saved["reference"] == names[0] and sorted(saved["frontier"]) == sorted(set(names) - {EXPERT_ROW})
    assert saved["rows"][names[0]]["at_fault_collision_equal_progress"] == saved["rows"][names[0]]["at_fault_collision"]
    assert sorted(saved["rows"]) == sorted(names) and saved["scenarios"] == [2]
    for name in names:
        assert saved["rows"][name]["count/score"] == 1
        assert 0.0 <= saved["rows"][name]["score"] <= 1.0
        assert saved["episodes"][name][0]["scenario"] == 2
    strips = sorted(p.name for p in (out / "figures-closed-loop").glob("closed_loop_*.png"))
    assert len(strips) == len(names) + 1 and "closed_loop_frontier.png" in strips  # a strip per row, the frontier
    assert all((out / "figures-closed-loop" / p).stat().st_size > 10_000 for p in strips)
    with pytest.raises(FileNotFoundError, match="not a run directory"):
        drive_main([str(tmp_path / "nothing")])
    with pytest.raises(ValueError, match="are the run's own"):
        drive_main([run, "--scenarios", "0:1"])
    state = load_checkpoint(Path(run) / "checkpoint.pt")
    state["config"]["data"]["source"] = "av2_forecasting"
    save_checkpoint(tmp_path / "av2" / "checkpoint.pt", state)  # checksummed anew: a run of another source
    with pytest.raises(ValueError, match="needs the SUMO source"):
        drive_main([str(tmp_path / "av2")])


def test_rows_are_means_with_standard_errors_over_episodes_and_seeds() -> None:
    from rl_prior.planning.closed_loop_metrics import over_seeds, summarize

    episodes = [{"at_fault_collision": v, "progress": p} for v, p in ((0.0, 10.0), (1.0, 20.0), (0.0, 30.0))]
    s = summarize(episodes)
    assert s["at_fault_collision"] == pytest.approx(1 / 3) and s["count/at_fault_collision"] == 3
    assert s["se/progress"] == pytest.approx(10.0 / np.sqrt(3))  # std (ddof 1) 10 over sqrt(3)
    assert "score" not in s and s["count/score"] == 0  # undefined where no episode has it
    seeds = over_seeds([summarize(episodes), summarize([{"at_fault_collision": 0.0, "progress": 40.0}])])
    assert seeds["seeds"] == 2 and seeds["progress"] == pytest.approx(30.0)
    assert seeds["se/progress"] == pytest.approx(np.std([20.0, 40.0], ddof=1) / np.sqrt(2))


def test_a_frontier_is_read_at_equal_progress_episode_by_episode() -> None:
    from rl_prior.planning.closed_loop_metrics import at_equal_progress, over_seeds, summarize

    def eps(progress, at_fault):  # noqa: ANN001, ANN202
        return [
            {"scenario": n, "progress": p, "at_fault_collision": a, "collision": a, "score": 1.0 - a}
            for n, (p, a) in enumerate(zip(progress, at_fault, strict=True))
        ]

    curve = [
        (0.1, eps([10.0, 20.0], [0.0, 0.0])),
        (0.4, eps([30.0, 40.0], [1.0, 0.0])),
        (1.0, eps([60.0, 60.0], [1.0, 1.0])),
    ]
    at = at_equal_progress(curve, 20.0)  # a quarter of the way from weight 0.1 (15 m) to 0.4 (35 m)
    assert at["at_fault_collision_equal_progress"] == pytest.approx(0.125)  # (0.25, 0) per episode
    assert at["se/at_fault_collision_equal_progress"] == pytest.approx(np.std([0.25, 0.0], ddof=1) / np.sqrt(2))
    assert at["progress_weight_equal_progress"] == pytest.approx(0.175) and at["count/collision_equal_progress"] == 2
    assert at_equal_progress(curve, 47.5)["at_fault_collision_equal_progress"] == pytest.approx(0.75)
    assert at_equal_progress(curve, 70.0) == {} and at_equal_progress(curve, 5.0) == {}  # off the frontier
    seeds = over_seeds([{**summarize(curve[0][1]), **at}, {**summarize(curve[1][1]), **at_equal_progress(curve, 35.0)}])
    assert seeds["seeds"] == 2
    assert seeds["at_fault_collision_equal_progress"] == pytest.approx((0.125 + 0.5) / 2)


def test_drive_sweeps_the_progress_weight_into_a_frontier_per_row(tmp_path) -> None:
    from rl_prior.drive import PRIVILEGED_ROW, drive_rows, format_frontiers, format_rows, row_summaries
    from rl_prior.planning.closed_loop_figures import plot_closed_loop_frontier

    config = EpisodeConfig(duration_s=1.5)
    rows, frontiers = drive_rows({"cv": cv}, [2], SMALL, config, progress_weights=[1.0, 0.02])
    assert sorted(frontiers) == sorted(["cv", PRIVILEGED_ROW])
    for name, curve in frontiers.items():  # the default weight (0.2) among the swept, in weight order
        assert [w for w, _ in curve] == [0.02, 0.2, 1.0]
        assert curve[1][1] == rows[name] and all(e["progress_weight"] == w for w, eps in curve for e in eps)
        assert curve[0][1][0]["progress"] < curve[2][1][0]["progress"]  # a bolder planner goes farther
    summaries, progress = row_summaries(rows, frontiers, "cv")
    assert progress == pytest.approx(summaries["cv"]["progress"])
    cv_row = summaries["cv"]  # read at its own progress: its own value
    assert cv_row["at_fault_collision_equal_progress"] == pytest.approx(cv_row["at_fault_collision"])
    assert cv_row["progress_weight_equal_progress"] == pytest.approx(0.2)
    assert "at-fault @ eq. progress %" in format_rows(summaries) and "w = 0.02" in format_frontiers(frontiers)
    path = plot_closed_loop_frontier(summaries, tmp_path / "frontier.png", frontiers, progress)
    assert path.stat().st_size > 10_000


def test_two_rows_are_compared_at_equal_progress_pair_by_pair() -> None:
    """Row A and row B, two runs each on the same two scenarios: each episode read at 20 m on its own run's
    curve, then A - B paired per scenario; ``only_a`` / ``only_b`` sum the positive / negative differences."""
    from rl_prior.planning.closed_loop_metrics import equal_progress_episodes, paired_at_equal_progress

    def curve(low, high, scenarios=(0, 1)):  # noqa: ANN001, ANN202  # at fault per scenario at 10 m and at 30 m
        def eps(progress, at_fault):  # noqa: ANN001, ANN202
            return [{"scenario": n, "progress": progress, "at_fault_collision": a}
                    for n, a in zip(scenarios, at_fault, strict=True)]  # fmt: skip

        return [(0.1, eps(10.0, low)), (0.4, eps(30.0, high))]

    a1, b1 = curve([0.0, 0.0], [0.0, 1.0]), curve([0.0, 1.0], [1.0, 1.0])  # halfway: A (0, 0.5), B (0.5, 1)
    a2, b2 = curve([0.0], [0.0], (2,)), curve([0.0], [0.0], (2,))
    weight, episodes = equal_progress_episodes(a1, 20.0)
    assert weight == pytest.approx(0.25) and episodes[1]["at_fault_collision"] == pytest.approx(0.5)
    assert equal_progress_episodes(a1, 40.0) is None
    p = paired_at_equal_progress([(a1, b1), (a2, b2)], 20.0)
    assert p["pairs"] == 3 and p["a"] == pytest.approx(0.5 / 3) and p["b"] == pytest.approx(1.5 / 3)
    assert p["difference"] == pytest.approx(-1 / 3)
    assert p["se/difference"] == pytest.approx(np.std([-0.5, -0.5, 0.0], ddof=1) / np.sqrt(3))
    assert p["only_a"] == 0.0 and p["only_b"] == pytest.approx(1.0)
    assert paired_at_equal_progress([(a1, b1)], 40.0) == {}
