"""The progress frontier: the re-chosen plan's progress never falls as its weight grows (the exchange argument
of ``rl_prior.planning.frontier``), interpolation at a progress in closed form, and its figure."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rl_prior.planning.costs import COST_TERMS, CostWeights
from rl_prior.planning.figures import FRONTIER_PANELS, frontier_figure
from rl_prior.planning.frontier import PROGRESS_KEY, WEIGHT_KEY, ProgressFrontier, at_progress, equal_progress
from rl_prior.planning.planner import choose

PROGRESS = COST_TERMS.index("progress")


def test_choose_is_the_weighted_argmin_and_progress_grows_with_its_weight() -> None:
    generator = torch.Generator().manual_seed(0)
    weights = [0.0, 0.05, 0.1, 0.2, 0.4, 1.0, 5.0]
    for _ in range(200):
        terms = torch.rand(300, len(COST_TERMS), generator=generator, dtype=torch.float64)
        terms[:, PROGRESS] *= -40.0  # metres, as a reward
        progress = []
        for w in weights:
            total, chosen = choose(terms, CostWeights(progress=w))
            others = CostWeights(progress=0.0).vector()
            expected = terms @ others - w * -terms[:, PROGRESS]  # c_p - w g_p
            torch.testing.assert_close(total, expected)
            assert chosen == int(expected.argmin())
            progress.append(float(-terms[chosen, PROGRESS]))
        assert progress == sorted(progress)  # non-decreasing in the weight
    # a weight this large makes the farthest proposal the plan
    assert choose(terms, CostWeights(progress=1e6))[1] == int((-terms[:, PROGRESS]).argmax())


def frontier(progress: list[float], collision: list[float], weights: list[float]) -> list[dict]:
    return [
        {WEIGHT_KEY: w, PROGRESS_KEY: x, "planning_collision/all": y, "count/planning_collision/all": 40}
        for x, y, w in zip(progress, collision, weights, strict=True)
    ]


def test_at_progress_interpolates_between_the_weights_around_it() -> None:
    points = frontier([10.0, 20.0, 30.0], [0.1, 0.2, 0.4], [0.1, 0.2, 0.3])
    key = "planning_collision/all"
    assert at_progress(points, 25.0, key) == pytest.approx(0.3)
    assert at_progress(points, 12.5, key) == pytest.approx(0.125)
    assert at_progress(points, 10.0, key) == pytest.approx(0.1)
    assert at_progress(points, 30.0, key) == pytest.approx(0.4)
    assert at_progress(points, 25.0, WEIGHT_KEY) == pytest.approx(0.25)
    assert at_progress(points, 9.99, key) is None and at_progress(points, 30.01, key) is None
    assert at_progress(points, 25.0, "planning_jerk/all") is None  # not in the points
    flat = frontier([10.0, 10.0, 30.0], [0.1, 0.3, 0.5], [0.1, 0.2, 0.3])
    assert at_progress(flat, 10.0, key) == 0.1  # the first segment holding it
    assert at_progress(flat, 20.0, key) == pytest.approx(0.4)

    out = equal_progress(points, 25.0)
    assert out["planning_collision_equal_progress/all"] == pytest.approx(0.3)
    assert out["count/planning_collision_equal_progress/all"] == 40
    assert out["planning_progress_weight_equal_progress/all"] == pytest.approx(0.25)
    assert out["count/planning_l2_5s_equal_progress/all"] == 0  # no L2 in these points: an empty cell
    outside = equal_progress(points, 40.0)
    assert outside["count/planning_collision_equal_progress/all"] == 0
    assert "planning_collision_equal_progress/all" not in outside


def test_bad_sweeps_are_named() -> None:
    with pytest.raises(ValueError, match="distinct and increasing"):
        ProgressFrontier(progress_weights=(0.2, 0.1))
    with pytest.raises(ValueError, match="distinct and increasing"):
        ProgressFrontier(progress_weights=())
    with pytest.raises(ValueError, match="negative"):
        ProgressFrontier(progress_weights=(-0.1, 0.2))


def test_the_frontier_figure_draws_every_row() -> None:
    rows = {
        "a": frontier([10.0, 20.0, 30.0], [0.1, 0.2, 0.4], [0.1, 0.2, 0.3]),
        "b": frontier([12.0, 22.0, 31.0], [0.05, 0.15, 0.3], [0.1, 0.2, 0.3]),
    }
    fig = frontier_figure(rows, default_weight=0.2, reference=20.0)
    collision = fig.axes[0]
    assert collision.get_title() == FRONTIER_PANELS[0][0]
    lines = [line.get_xydata() for line in collision.get_lines()]
    # per row: its curve in %, then its starred default point; then the reference line
    np.testing.assert_allclose(lines[0], [[10, 10], [20, 20], [30, 40]])
    np.testing.assert_allclose(lines[1], [[20, 20]])
    np.testing.assert_allclose(lines[2], [[12, 5], [22, 15], [31, 30]])
    np.testing.assert_allclose(lines[4][:, 0], [20, 20])
    assert len(fig.axes[1].get_lines()) == 1  # no at-fault key: only the reference line
