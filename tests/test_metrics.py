"""Forecasting metrics (``rl_prior.metrics``) on hand-made lanes and hand-placed samples.

Grid: 1 m pixels over x in [-2, 8), y in [-4, 4) (``GRID``): a point's pixel is read off its coordinates, a
rectangle ``(x0, x1, y0, y1)`` of ``lane_mask`` holds exactly the points with x0 <= x < x1, y0 <= y < y1.
T = 3 waypoints, S = 2 samples. Every expected number below is worked out in the comments.
"""

from __future__ import annotations

import csv
import doctest
import math

import numpy as np
import pytest
import torch
from lane_samples import lane_mask
from matplotlib.image import imread
from tensordict import TensorDict

import rl_prior.metrics.forecasting
from rl_prior import keys
from rl_prior.actions import MOVING_ACTIONS, Action
from rl_prior.distributions import TrajectoryMixture
from rl_prior.grid import RasterGrid
from rl_prior.metrics import (
    CELLS,
    DEFAULT_COLUMNS,
    METRICS,
    TABLE1_COLUMNS,
    ForecastMetrics,
    evaluation_samples,
    format_table,
    plot_actor_forecast,
    plot_batch_actor,
    write_table,
)

GRID = RasterGrid(x_min=-2.0, x_max=8.0, y_min=-4.0, y_max=4.0, resolution=1.0)
NAN = math.nan
L2PI = math.log(2.0 * math.pi)  # -log N(mu | mu, I) per 2-D waypoint
STRAIGHT_LANE = (-2, 8, -1, 1)
ROUTE_AHEAD = (4, 8, -1, 1)

# actor: (action, reachable rects, route rects, ground truth [T, 2], valid [T], samples [S, T, 2], NLL offset)
ACTORS = [
    # 0 straight. gt (0,0) (2,0) (4.5,0): final in the lane; in the route at t=2 -> positive.
    #   s0 (0,0) (2,0) (4.5,0.5): d = 0, 0, 0.5 -> ADE 1/6, final inside; in the route at t=2 -> TP
    #   s1 (0,0) (2,3) (4.5,3):   d = 0, 3, 3   -> ADE 2,   final outside (y=3); never in the route -> FN
    #   meanADE 13/12, minADE 1/6, minFDE 0.5, FLE 1/2; TP 1/2, FN 1/2. NLL: loc = gt + (1, 0) -> 1/2 + log 2pi
    #   per waypoint, 3/2 + 3 log 2pi per trajectory.
    (
        Action.STRAIGHT,
        [STRAIGHT_LANE],
        [ROUTE_AHEAD],
        [[0, 0], [2, 0], [4.5, 0]],
        [1, 1, 1],
        [[[0, 0], [2, 0], [4.5, 0.5]], [[0, 0], [2, 3], [4.5, 3]]],
        1.0,
    ),
    # 1 left. lanes: straight x < 4 plus a left turn x in [2,4), y in [1,4). gt (0,0) (2,0) (3,3): final in the
    #   turn; never in the route -> negative.
    #   s0 = gt: ADE 0, final inside, not in the route.
    #   s1 (0,0) (5,0) (6,7): d = 0, 3, 5 -> ADE 8/3; final off the grid (y=7) -> outside; (5,0) in route -> FP
    #   meanADE 4/3, minADE 0, minFDE 0, FLE 1/2; FP 1/2.
    (
        Action.LEFT,
        [(-2, 4, -1, 1), (2, 4, 1, 4)],
        [ROUTE_AHEAD],
        [[0, 0], [2, 0], [3, 3]],
        [1, 1, 1],
        [[[0, 0], [2, 0], [3, 3]], [[0, 0], [5, 0], [6, 7]]],
        0.0,
    ),
    # 2 right, the 5 s waypoint not logged: no minFDE, no FLE, no trajectory NLL. Route: x in [1,3), y in [-4,-1).
    #   s0 (0,0) (2,-2) (100,100): d = 0, 2 -> ADE 1; (2,-2) in the route -> FP
    #   s1 (0,0) (2,1) (2,-3):     d = 0, 1 -> ADE 1/2; (2,-3) is in the route but at an unlogged step: negative
    #   meanADE 3/4, minADE 1/2; FP 1/2.
    (
        Action.RIGHT,
        [STRAIGHT_LANE],
        [(1, 3, -4, -1)],
        [[0, 0], [2, 0], [NAN, NAN]],
        [1, 1, 0],
        [[[0, 0], [2, -2], [100, 100]], [[0, 0], [2, 1], [2, -3]]],
        0.0,
    ),
    # 3 straight, the ground truth ends outside its lanes (y=2): no FLE, everything else counts. No route.
    #   s0 = gt: ADE 0; s1 (0,0) (2,0) (4,-1): d = 0, 0, 3 -> ADE 1. meanADE 1/2, minADE 0, minFDE 0.
    (
        Action.STRAIGHT,
        [STRAIGHT_LANE],
        [],
        [[0, 0], [2, 0], [4, 2]],
        [1, 1, 1],
        [[[0, 0], [2, 0], [4, 2]], [[0, 0], [2, 0], [4, -1]]],
        0.0,
    ),
    # 4 stationary, with wild samples: omitted, counted.
    (Action.STATIONARY, [STRAIGHT_LANE], [ROUTE_AHEAD], [[0, 0]] * 3, [1, 1, 1], [[[0, 0], [5, 0], [7, 3]]] * 2, 0.0),
    # 5 left with no logged future: skipped, counted.
    (Action.LEFT, [STRAIGHT_LANE], [ROUTE_AHEAD], [[NAN, NAN]] * 3, [0, 0, 0], [[[0, 0], [5, 0], [7, 3]]] * 2, 0.0),
    # 6 unknown label: omitted, counted.
    (Action.UNKNOWN, [STRAIGHT_LANE], [ROUTE_AHEAD], [[0, 0]] * 3, [1, 1, 1], [[[0, 0], [5, 0], [7, 3]]] * 2, 0.0),
]

# Cells: straight = actors 0, 3; left = 1; right = 2; all = 0..3.
EXPECTED = {
    "fle/straight": 0.5,  # actor 0 only
    "fle/left": 0.5,
    "fle/all": 0.5,  # (1/2 + 1/2) / 2
    "mean_ade/straight": (13 / 12 + 1 / 2) / 2,
    "mean_ade/left": 4 / 3,
    "mean_ade/right": 3 / 4,
    "mean_ade/all": (13 / 12 + 4 / 3 + 3 / 4 + 1 / 2) / 4,  # 11/12
    "min_ade/straight": (1 / 6 + 0) / 2,
    "min_ade/left": 0.0,
    "min_ade/right": 0.5,
    "min_ade/all": (1 / 6 + 0 + 1 / 2 + 0) / 4,
    # point forecast = the one mode's mean = gt + the NLL offset: actor 0 is 1 m off at every waypoint
    "point_ade/straight": (1.0 + 0) / 2,
    "point_ade/left": 0.0,
    "point_ade/right": 0.0,
    "point_ade/all": 1.0 / 4,
    "min_fde/straight": (0.5 + 0) / 2,
    "min_fde/left": 0.0,
    "min_fde/all": (0.5 + 0 + 0) / 3,  # actors 0, 1, 3
    "nll_waypoint/straight": ((0.5 + L2PI) + L2PI) / 2,
    "nll_waypoint/left": L2PI,
    "nll_waypoint/right": L2PI,
    "nll_waypoint/all": (0.5 + 4 * L2PI) / 4,
    "nll_trajectory/straight": ((1.5 + 3 * L2PI) + 3 * L2PI) / 2,
    "nll_trajectory/left": 3 * L2PI,
    "nll_trajectory/all": (1.5 + 9 * L2PI) / 3,  # actors 0, 1, 3
    "route_precision/straight": 1.0,  # TP 1/2, FP 0
    "route_precision/left": 0.0,  # FP 1/2
    "route_precision/right": 0.0,
    "route_precision/all": 0.5 / (0.5 + 1.0),  # TP 1/2, FP 1/2 + 1/2
    "route_recall/straight": 0.5,  # TP 1/2, FN 1/2
    "route_recall/all": 0.5,
}
EXPECTED_COUNTS = {
    "fle": {"straight": 1, "left": 1, "right": 0, "all": 2},
    "mean_ade": {"straight": 2, "left": 1, "right": 1, "all": 4},
    "min_fde": {"straight": 2, "left": 1, "right": 0, "all": 3},
    "nll_trajectory": {"straight": 2, "left": 1, "right": 0, "all": 3},
    "route_precision": {"straight": 1, "left": 1, "right": 1, "all": 3},  # actors with a positive sample
    "route_recall": {"straight": 1, "left": 0, "right": 0, "all": 1},  # actors with a positive ground truth
}


def hand_batch(actors=ACTORS) -> tuple[torch.Tensor, TrajectoryMixture, TensorDict]:
    """Samples ``[S, B, T, 2]``, a one-mode mixture centred on the ground truth (+ the NLL offset along x, unit
    covariance) and the per-actor batch, from the table above."""
    future = torch.tensor([a[3] for a in actors], dtype=torch.float32)
    batch = TensorDict(
        {
            keys.ACTION_LABEL: torch.tensor([int(a[0]) for a in actors]),
            keys.REACHABLE_MASK: torch.stack([lane_mask(a[1], GRID) for a in actors]),
            keys.ROUTE_MASK: torch.stack([lane_mask(a[2], GRID) for a in actors]),
            keys.FUTURE: future,
            keys.FUTURE_VALID: torch.tensor([a[4] for a in actors], dtype=torch.bool),
            keys.TRACK_INDEX: torch.arange(len(actors)) + 100,
        },
        batch_size=[len(actors)],
    )
    samples = torch.tensor([a[5] for a in actors], dtype=torch.float32).transpose(0, 1)
    offset = torch.tensor([[a[6], 0.0] for a in actors]).view(-1, 1, 1, 2)
    loc = torch.nan_to_num(future).unsqueeze(1) + offset
    b, t = future.shape[:2]
    dist = TrajectoryMixture(torch.zeros(b, 1), loc, torch.eye(2).expand(b, 1, t, 2, 2))
    return samples, dist, batch


def hand_result(actors=ACTORS) -> dict:
    metrics = ForecastMetrics(GRID)
    metrics.update(*hand_batch(actors))
    return metrics.compute()


def test_hand_computed_values() -> None:
    result = hand_result()
    values = {k: v for k, v in result.items() if not k.startswith("count/")}
    assert values.keys() == EXPECTED.keys()  # every other cell is empty, and absent
    for key, expected in EXPECTED.items():
        rel = 1e-6 if key.startswith("nll") else 1e-12  # log-densities in float32; distances here are exact
        assert result[key] == pytest.approx(expected, rel=rel, abs=1e-12), key
    for metric, cells in EXPECTED_COUNTS.items():
        for cell, count in cells.items():
            assert result[f"count/{metric}/{cell}"] == count, (metric, cell)
    assert result["count/min_ade/all"] == result["count/nll_waypoint/all"] == 4


def test_omitted_and_skipped_actors_are_counted_and_change_nothing() -> None:
    result = hand_result()
    counts = {a.label: result[f"count/actors/{a.label}"] for a in Action}
    assert counts == {"unknown": 1, "straight": 2, "left": 1, "right": 1, "stationary": 1}
    skipped = {a.label: result[f"count/skipped_no_future/{a.label}"] for a in Action}
    assert skipped == {"unknown": 0, "straight": 0, "left": 1, "right": 0, "stationary": 0}
    without = hand_result(ACTORS[:4])  # the same batch minus the stationary, no-future and unknown actors
    for key, value in without.items():
        if key.startswith(("count/actors/", "count/skipped_no_future/")):
            continue
        assert result[key] == pytest.approx(value, rel=1e-12), key
    assert not any(math.isnan(v) for v in result.values())


def test_nothing_but_an_all_invalid_actor() -> None:
    metrics = ForecastMetrics(GRID)
    metrics.update(*hand_batch([ACTORS[5]]))
    result = metrics.compute()
    assert result["count/skipped_no_future/left"] == 1
    assert all(result[f"count/{m}/{c}"] == 0 for m in METRICS for c in CELLS)
    assert not any(k for k in result if not k.startswith("count/"))  # no value at all, and no NaN


def random_batch(generator: torch.Generator, B: int, T: int = 5, S: int = 7) -> tuple:
    """Random lanes, futures, labels (all five codes) and validity (some actors with none) on ``GRID``."""
    future = torch.cumsum(torch.randn(B, T, 2, generator=generator), 1)
    valid = torch.rand(B, T, generator=generator) > 0.25
    valid[:3] = False  # a few actors with no logged future
    future[~valid] = NAN
    X, Y = GRID.shape
    batch = TensorDict(
        {
            keys.ACTION_LABEL: torch.randint(-1, 4, (B,), generator=generator),
            keys.REACHABLE_MASK: torch.rand(B, X, Y, generator=generator) > 0.4,
            keys.ROUTE_MASK: torch.rand(B, X, Y, generator=generator) > 0.5,
            keys.FUTURE: future,
            keys.FUTURE_VALID: valid,
        },
        batch_size=[B],
    )
    K = 3
    loc = torch.nan_to_num(future).unsqueeze(1) + torch.randn(B, K, T, 2, generator=generator)
    diag = 0.3 + torch.rand(B, K, T, 2, generator=generator)
    tril = torch.diag_embed(diag)
    tril[..., 1, 0] = 0.2 * torch.randn(B, K, T, generator=generator)
    dist = TrajectoryMixture(torch.randn(B, K, generator=generator), loc, tril)
    torch.manual_seed(int(torch.randint(0, 2**31, (1,), generator=generator)))
    return evaluation_samples(dist, S), dist, batch


def test_streaming_equals_concatenated() -> None:
    generator = torch.Generator().manual_seed(0)
    parts = [random_batch(generator, b) for b in (7, 13, 20)]
    streamed = ForecastMetrics(GRID)
    for part in parts:
        streamed.update(*part)
    samples = torch.cat([p[0] for p in parts], 1)
    batch = torch.cat([p[2] for p in parts])
    dist = TrajectoryMixture(*(torch.cat([getattr(p[1], n) for p in parts]) for n in ("logits", "loc", "scale_tril")))
    whole = ForecastMetrics(GRID)
    whole.update(samples, dist, batch)
    a, b = streamed.compute(), whole.compute()
    assert a.keys() - {"count/batches"} == b.keys() - {"count/batches"}
    assert a["count/batches"] == 3 and b["count/batches"] == 1
    for key in a.keys() - {"count/batches"}:
        assert a[key] == pytest.approx(b[key], rel=1e-12, abs=1e-12), key
    assert sum(a[f"count/skipped_no_future/{x.label}"] for x in Action) == 9  # 3 per batch
    assert {f"{m}/{c}" for m in METRICS for c in CELLS} <= a.keys()  # 40 random actors fill every cell


def test_statistics_of_the_smooth_sampler() -> None:
    """One Gaussian mode centred on a straight ground truth with sigma = 1 m, lane |y| < 1 m.

    The smooth sampler shares one eps per sample across t, so every waypoint is off by the same sigma * eps:
    ADE_s = |eps_s| (Rayleigh, mean sqrt(pi/2) = 1.2533) and the 5 s waypoint leaves the lane when
    |eps_y| >= 1, probability 2 (1 - Phi(1)) = 0.3173. 200 actors x 50 samples: standard errors 0.0066 and
    0.0047; tolerances are about 4 of them.
    """
    torch.manual_seed(0)
    B, T = 200, 3
    future = torch.tensor([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]).expand(B, T, 2)
    dist = TrajectoryMixture(torch.zeros(B, 1), future.unsqueeze(1), torch.eye(2).expand(B, 1, T, 2, 2))
    batch = TensorDict(
        {
            keys.ACTION_LABEL: torch.full((B,), int(Action.STRAIGHT)),
            keys.REACHABLE_MASK: lane_mask([STRAIGHT_LANE], GRID).expand(B, *GRID.shape),
            keys.FUTURE: future,
            keys.FUTURE_VALID: torch.ones(B, T, dtype=torch.bool),
        },
        batch_size=[B],
    )
    metrics = ForecastMetrics(GRID, route=False)
    metrics.update(evaluation_samples(dist), dist, batch)
    result = metrics.compute()
    assert result["mean_ade/straight"] == pytest.approx(math.sqrt(math.pi / 2), abs=0.027)
    assert result["fle/straight"] == pytest.approx(2 * (1 - 0.8413447), abs=0.02)
    assert result["min_ade/straight"] < 0.2  # the best of 50 Rayleigh draws: median about 0.17
    assert result["count/route_precision/all"] == 0 and "route_precision/all" not in result


def test_without_distribution_counts_the_batch_and_reports_no_nll() -> None:
    samples, _, batch = hand_batch()
    metrics = ForecastMetrics(GRID)
    metrics.update(samples, None, batch)
    result = metrics.compute()
    assert result["count/batches_without_dist"] == 1
    assert result["count/nll_waypoint/all"] == 0 and "nll_waypoint/all" not in result
    assert result["mean_ade/all"] == pytest.approx(EXPECTED["mean_ade/all"])
    assert result["count/point_ade/all"] == 0 and "point_ade/all" not in result  # no mixture, no point forecast


def test_point_forecast_is_the_most_likely_modes_mean_or_the_one_given() -> None:
    """Two modes: mode 0 on the ground truth, mode 1 (more likely) 2 m to the left of it at every waypoint:
    the point ADE is 2 (mode 1's mean), whatever the samples; an explicit ``point`` replaces it."""
    samples, _, batch = hand_batch(ACTORS[:4])
    future = torch.nan_to_num(batch.get(keys.FUTURE))
    b, t = future.shape[:2]
    loc = torch.stack([future, future + torch.tensor([0.0, 2.0])], 1)
    dist = TrajectoryMixture(torch.tensor([[0.0, 1.0]] * b), loc, torch.eye(2).expand(b, 2, t, 2, 2))
    metrics = ForecastMetrics(GRID)
    metrics.update(samples, dist, batch)
    result = metrics.compute()
    assert result["point_ade/all"] == pytest.approx(2.0, rel=1e-12)
    assert result["count/point_ade/all"] == 4 and result["count/point_ade/straight"] == 2
    assert result["mean_ade/all"] == pytest.approx(EXPECTED["mean_ade/all"])  # the samples are unchanged
    metrics.reset()
    metrics.update(samples, None, batch, point=future)  # the ground truth itself: 0
    assert metrics.compute()["point_ade/all"] == 0.0
    with pytest.raises(ValueError, match=r"point must be \[B=4, T=3, 2\]"):
        metrics.update(samples, None, batch, point=future[:, :2])
    with pytest.raises(ValueError, match="non-finite point forecast"):
        metrics.update(samples, None, batch, point=torch.full_like(future, NAN))


def _with(batch: TensorDict, key, value) -> TensorDict:
    batch = batch.clone()
    batch.set(key, value)
    return batch


def _bad_inputs():
    samples, dist, batch = hand_batch()
    nan_samples = samples.clone()
    nan_samples[1, 3, 2, 0] = NAN
    bad_truth = batch.get(keys.FUTURE).clone()
    bad_truth[0, 1, 1] = NAN  # a logged waypoint
    B = batch.batch_size[0]
    return [
        ("nan samples", (nan_samples, dist, batch), ValueError, r"non-finite.*positions \[3\].*track_index \[103\]"),
        ("samples without S", (samples[0], dist, batch), ValueError, r"samples must be \[S >= 1, B, T, 2\]"),
        ("integer samples", (samples.long(), dist, batch), TypeError, "floating point"),
        ("B mismatch", (samples[:, :3], dist, batch), ValueError, "does not match samples' B=3"),
        ("T mismatch", (samples[:, :, :2], dist, batch), ValueError, r"ground_truth.future must be \[7, 2, 2\]"),
        ("nan ground truth", (samples, dist, _with(batch, keys.FUTURE, bad_truth)), ValueError, r"ground truth.*\[0\]"),
        (
            "float validity",
            (samples, dist, _with(batch, keys.FUTURE_VALID, batch.get(keys.FUTURE_VALID).float())),
            TypeError,
            "future_valid must be torch.bool",
        ),
        (
            "unknown action code",
            (samples, dist, _with(batch, keys.ACTION_LABEL, torch.full((B,), 7))),
            ValueError,
            r"values \[7\] are not rl_prior.actions.Action codes",
        ),
        ("no route mask", (samples, dist, batch.exclude(keys.ROUTE_MASK)), KeyError, "prior.route_mask"),
        (
            "mask off the grid",
            (samples, dist, _with(batch, keys.REACHABLE_MASK, torch.ones(B, 4, 4, dtype=torch.bool))),
            ValueError,
            r"reachable_mask must be \[7, 10, 8\]",
        ),
        ("dist mismatch", (samples, _sub_dist(dist, 3), batch), ValueError, "distribution has"),
    ]


def _sub_dist(dist: TrajectoryMixture, n: int) -> TrajectoryMixture:
    return TrajectoryMixture(dist.logits[:n], dist.loc[:n], dist.scale_tril[:n])


@pytest.mark.parametrize("case", _bad_inputs(), ids=lambda c: c[0])
def test_bad_input_is_named_and_leaves_totals_unchanged(case) -> None:
    _, args, error, match = case
    metrics = ForecastMetrics(GRID)
    metrics.update(*hand_batch())
    before = metrics.totals.clone()
    with pytest.raises(error, match=match):
        metrics.update(*args)
    assert torch.equal(metrics.totals, before) and metrics.num_batches == 1


def test_table_markdown_and_csv(tmp_path) -> None:
    no_route = ForecastMetrics(GRID, route=False)
    no_route.update(*hand_batch())
    rows = {"hand": hand_result(), "no route": no_route.compute()}
    md_path, csv_path = write_table(rows, tmp_path / "sub" / "forecasting")
    assert (md_path.name, csv_path.name) == ("forecasting.md", "forecasting.csv")
    lines = md_path.read_text().splitlines()
    headers = [h.strip() for h in lines[0].strip("|").split("|")]
    assert headers[:10] == ["model", *(c.header for c in TABLE1_COLUMNS)]
    assert headers[1:4] == ["FLE (%) straight", "FLE (%) left", "FLE (%) right"]
    hand_cells = [c.strip() for c in lines[2].strip("|").split("|")]
    # FLE % 50.00 50.00 empty; meanADE 19/24 = 0.79, 4/3 = 1.33, 3/4 = 0.75; minADE 1/12 = 0.08, 0, 0.50
    assert hand_cells[:10] == ["hand", "50.00", "50.00", "NaN (n=0)", "0.79", "1.33", "0.75", "0.08", "0.00", "0.50"]
    assert hand_cells[-3:] == ["33.3", "50.0", "4"]  # route precision 1/3, recall 1/2, 4 moving actors
    assert [c.strip() for c in lines[3].strip("|").split("|")][-3:] == ["NaN (n=0)", "NaN (n=0)", "4"]
    assert md_path.read_text() == format_table(rows)

    with csv_path.open() as f:
        table = list(csv.DictReader(f))
    assert [r["model"] for r in table] == ["hand", "no route"]
    assert float(table[0]["FLE (%) straight"]) == pytest.approx(50.0)
    assert float(table[0]["meanADE (m) straight"]) == pytest.approx(19 / 24)
    assert table[0]["FLE (%) right"] == "nan" and table[0]["FLE (%) right n"] == "0"
    assert table[0]["minFDE (m) all n"] == "3"
    assert len(table[0]) == 1 + 2 * len(DEFAULT_COLUMNS)


def test_table_rejects_rows_that_are_not_metrics_results(tmp_path) -> None:
    with pytest.raises(KeyError, match="count/fle/straight"):
        format_table({"model": {"fle/straight": 0.1}})
    with pytest.raises(ValueError, match="no rows"):
        write_table({}, tmp_path / "empty")


def test_figure_writes_a_png(tmp_path) -> None:
    samples, _, batch = hand_batch()
    path = plot_batch_actor(batch, samples, 1, GRID, tmp_path / "actor.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = imread(path)
    assert image.shape[0] > 300 and image.shape[1] > 300
    assert image[..., :3].std() > 0.05  # more than a blank canvas


def test_figure_rejects_mismatched_shapes(tmp_path) -> None:
    mask = np.zeros(GRID.shape, dtype=bool)
    with pytest.raises(ValueError, match="samples"):
        plot_actor_forecast(mask, np.zeros((3, 2)), np.ones(3, bool), np.zeros((5, 4, 2)), GRID, tmp_path / "x.png")


def test_action_codes() -> None:
    assert [int(a) for a in MOVING_ACTIONS] == [0, 1, 2]
    assert (int(Action.STATIONARY), int(Action.UNKNOWN)) == (3, -1)
    assert CELLS == ("straight", "left", "right", "all")


def test_docstring_example_runs() -> None:
    result = doctest.testmod(rl_prior.metrics.forecasting, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
