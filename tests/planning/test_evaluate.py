"""Planning evaluation on a real simulator scenario: non-compliance recall on its labelled violators, every
scene planned, and the figures written."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sumo_configs import VIOLATORS

from rl_prior import keys
from rl_prior.data.samples import SampleConfig, build_samples
from rl_prior.data.sumo import simulate
from rl_prior.planning import evaluate_planning
from rl_prior.planning.evaluate import SCENE_KEY
from rl_prior.planning.figures import plot_plan_comparison, plot_scene_forecasts
from rl_prior.planning.metrics import RECALL_MIN_ADE_M, RECALL_MIN_FDE_M
from rl_prior.training.curves import HELD_OUT_SCALARS, plot_training_curves, training_figure, training_series

SEED, SCENARIO = 1, 13  # a SUMO scenario (21 actors, 2 pedestrians) with a red-light run and a solid-line crossing


@pytest.fixture(scope="module")
def scenario_samples():
    scenario = simulate(SEED, VIOLATORS).scenarios[SCENARIO]
    samples, _ = build_samples(scenario, SampleConfig())
    return scenario, samples


def oracle(batch):
    """The logged future (zeros where not logged) as 50 identical samples."""
    return batch.get(keys.FUTURE)[None].expand(50, -1, -1, -1)


def standing(batch):
    """A deterministic forecaster: every actor stays where it is ([B, T, 2], planned as one sample)."""
    return torch.zeros_like(batch.get(keys.FUTURE))


def test_recall_on_labelled_violators(scenario_samples) -> None:
    scenario, samples = scenario_samples
    assert scenario.violations["solid_line"].any()
    index = torch.arange(samples.batch_size[0])
    grid = SampleConfig().grid
    # the violators, independently: a labelled violation of the track within (t0, t0 + 5 s]
    track, t0 = samples.get(keys.TRACK_INDEX).numpy(), samples.get(keys.TIME_INDEX).numpy()
    labels = scenario.violations["solid_line"] | scenario.violations["red_light"]
    violator = np.array([labels[r, t + 1 : t + 51].any() for r, t in zip(track, t0, strict=True)])
    final = samples.get(keys.FUTURE_VALID)[:, -1].numpy()
    future = samples.get(keys.FUTURE).numpy()
    assert (violator & final).sum() >= 1

    result = evaluate_planning(oracle, samples, index, lambda i: scenario, grid)
    m = result.metrics
    assert m["count/recall_violator/all"] == (violator & final).sum()
    assert m["count/recall_compliant/all"] == (~violator & final).sum()
    assert m["recall_violator/all"] == 1.0 and m["recall_compliant/all"] == 1.0  # the truth covers itself

    # standing still covers exactly the actors that move less than the thresholds
    valid = samples.get(keys.FUTURE_VALID).numpy()
    dist = np.linalg.norm(future, axis=-1)
    ade = (dist * valid).sum(-1) / valid.sum(-1)
    covered = (ade <= RECALL_MIN_ADE_M) & (dist[:, -1] <= RECALL_MIN_FDE_M)
    standing_m = evaluate_planning(standing, samples, index, lambda i: scenario, grid).metrics
    expected = covered[violator & final].mean()
    assert standing_m["recall_violator/all"] == pytest.approx(expected)
    assert standing_m["recall_compliant/all"] == pytest.approx(covered[~violator & final].mean())


def test_every_scene_is_planned_and_figures_are_written(scenario_samples, tmp_path) -> None:
    scenario, samples = scenario_samples
    index = torch.arange(samples.batch_size[0])
    grid = SampleConfig().grid
    scenes = torch.unique(samples.get(keys.TIME_INDEX)).numel()
    first = int(samples.get(keys.TIME_INDEX).min())  # scenario 0: the key is the time index
    a = evaluate_planning(oracle, samples, index, lambda i: scenario, grid, records={first})
    b = evaluate_planning(standing, samples, index, lambda i: scenario, grid, records={first})
    assert a.metrics["count/planning_collision/all"] == scenes == len(a.per_scene)
    for name in ("collision", "l2_5s", "lateral_acceleration", "jerk", "progress_5s"):
        assert np.isfinite(a.metrics[f"planning_{name}/all"])
    assert 0.0 <= a.metrics["planning_collision/all"] <= 1.0
    assert list(a.records) == [first] and first // SCENE_KEY == 0
    paths = [
        plot_scene_forecasts(a.records[first], tmp_path / "figures" / "scene_forecasts.png"),
        plot_plan_comparison([b.records[first], a.records[first]], ["standing", "oracle"], tmp_path / "cmp.png"),
    ]
    scalars = tmp_path / "run" / "logs" / "scalars"
    scalars.mkdir(parents=True)
    (scalars / "loss.csv").write_text("".join(f"{10 * i},{5.0 / (i + 1)}\n" for i in range(1, 8)))
    (scalars / "reward_mean.csv").write_text("".join(f"{10 * i},{-1.0 + 0.1 * i}\n" for i in range(1, 8)))
    paths.append(plot_training_curves(tmp_path / "run", tmp_path / "run" / "figures" / "training_curves.png"))
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    assert plot_training_curves(tmp_path / "nothing", tmp_path / "none.png") is None


def test_the_frontier_re_chooses_every_plan(scenario_samples) -> None:
    """On a real scene set: the frontier's point at the planner's own weight is the evaluation itself, and
    every point is what planning again with that weight gives (the whole path: new proposals, costs, plan)."""
    from dataclasses import replace

    from rl_prior.planning.frontier import PROGRESS_KEY, WEIGHT_KEY, at_progress
    from rl_prior.planning.planner import PlannerConfig

    scenario, samples = scenario_samples
    index = torch.arange(samples.batch_size[0])
    grid = SampleConfig().grid
    weights = (0.05, 0.2, 1.0)
    result = evaluate_planning(standing, samples, index, lambda i: scenario, grid, progress_weights=weights)
    assert [p[WEIGHT_KEY] for p in result.frontier] == list(weights)
    planning = lambda m: {k: v for k, v in m.items() if "planning_" in k}  # noqa: E731
    default = result.frontier[1]
    assert set(default) == {WEIGHT_KEY, *planning(result.metrics)}
    assert planning(default) == planning(result.metrics)
    for point in (result.frontier[0], result.frontier[2]):
        config = PlannerConfig(weights=replace(PlannerConfig().weights, progress=point[WEIGHT_KEY]))
        again = evaluate_planning(standing, samples, index, lambda i: scenario, grid, config).metrics
        assert planning(point) == pytest.approx(planning(again))
    progress = [p[PROGRESS_KEY] for p in result.frontier]
    assert progress == sorted(progress) and progress[0] < progress[-1]  # the weight moves the plans
    value = at_progress(result.frontier, default[PROGRESS_KEY], "planning_collision/all")
    assert value is not None and 0.0 <= value <= 1.0


def test_training_curves_have_the_held_out_panels(tmp_path) -> None:
    """A history with the periodic held-out scalars (logged every 50 steps, the training scalars every 10)
    gets the reward, FLE, ADE and loss panels, each line its logged points; without them, a note says so."""
    train_rows = [{"step": s, "loss": 5.0 / s, "reward_mean": -1.0 + 0.01 * s} for s in range(10, 210, 10)]
    eval_rows = [
        {"step": s, "eval_fle": 40.0 - 0.1 * s, "eval_mean_ade": 9.0 - 0.02 * s, "eval_min_ade": 2.0 - 0.004 * s}
        for s in range(50, 250, 50)
    ]
    series = training_series(train_rows + eval_rows)
    fig = training_figure(series, "synthetic")
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == [
        "reward (reward_mean)",
        "held-out FLE, all moving actors (%)",
        "held-out ADE, all moving actors (m)",
        "loss",
    ]
    lines = {ax.get_title(): {line.get_label(): line.get_xydata() for line in ax.get_lines()} for ax in fig.axes}
    ade = lines["held-out ADE, all moving actors (m)"]
    assert sorted(ade) == ["eval_mean_ade", "eval_min_ade"]  # point ADE not logged: no line
    np.testing.assert_allclose(ade["eval_min_ade"], [[s, 2.0 - 0.004 * s] for s in (50, 100, 150, 200)])
    assert len(lines["reward (reward_mean)"]["reward_mean"]) == 20
    # the same history as the CSV logger writes it (name -> rows), and a run with only a checkpoint
    by_name = {n: [(s, v) for s, v in rows.tolist()] for n, rows in series.items()}
    assert all(np.array_equal(training_series(by_name)[n], series[n]) for n in series)
    torch.save({"history": train_rows + eval_rows}, tmp_path / "checkpoint.pt")
    assert plot_training_curves(tmp_path, tmp_path / "curves.png").stat().st_size > 10_000

    plain = training_figure(training_series(train_rows))
    assert [ax.get_title() for ax in plain.axes] == ["reward (reward_mean)", "loss", "held-out evaluation"]
    note = plain.axes[-1].texts[0].get_text()
    assert all(name in note for name in HELD_OUT_SCALARS)
    with pytest.raises(ValueError, match="without its step"):
        training_series([{"loss": 1.0}])


def test_bad_violation_labels_are_named() -> None:
    from dataclasses import replace

    from hand_maps import two_lane_road

    from rl_prior.data.scenario import DataFormatError

    from .scenes import STEPS, constant_velocity_scenario

    scenario = constant_velocity_scenario(two_lane_road("DASHED_WHITE", "DASHED_WHITE"), [((0.0, -1.75), 0.0, 5.0)])
    with pytest.raises(DataFormatError, match="violations"):
        replace(scenario, violations={"red_light": np.zeros((1, STEPS - 1), dtype=bool)})
    with pytest.raises(DataFormatError, match="unknown violation kind"):
        replace(scenario, violations={"speeding": np.zeros((1, STEPS), dtype=bool)})
