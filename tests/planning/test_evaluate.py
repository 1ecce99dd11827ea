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
from rl_prior.planning.figures import plot_plan_comparison, plot_scene_forecasts, plot_training_curves
from rl_prior.planning.metrics import RECALL_MIN_ADE_M, RECALL_MIN_FDE_M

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
