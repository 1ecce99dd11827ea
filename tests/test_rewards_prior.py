"""Eq. 1 and Eq. 2 case by case, the combined PriorReward against them, out-of-extent handling, bad input, and
the relaxed (differentiable) priors' gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hand_maps import LANE_WIDTH, two_lane_road
from tensordict import TensorDict

from rl_prior import keys
from rl_prior.grid import RasterGrid
from rl_prior.maps import MarkType
from rl_prior.maps.raster import centerline_distance_field, lane_mask, reachable_distance_field
from rl_prior.rewards import (
    PriorReward,
    PriorRewardConfig,
    RelaxedPriorLoss,
    reachable_lanes_reward,
    sample_field,
    sdv_route_reward,
)

GRID = RasterGrid(x_min=-10.0, x_max=10.0, y_min=-5.0, y_max=5.0, resolution=0.5)  # 40 x 20 pixels
T_ = torch.tensor


@pytest.mark.parametrize(
    ("wp", "gt", "expected"),
    [(True, True, 2.0), (False, True, -2.0), (True, False, 0.0), (False, False, 0.0)],
)
def test_eq1_every_case(wp, gt, expected):
    assert reachable_lanes_reward(T_([wp]), T_([gt]), r_d=2.0).item() == expected


@pytest.mark.parametrize(
    ("wp", "gt", "expected"),
    [(True, True, 3.0), (True, False, -5.0), (False, False, 0.25), (False, True, -7.0)],
)
def test_eq2_every_case(wp, gt, expected):
    out = sdv_route_reward(T_([wp]), T_([gt]), r_tp=3.0, r_fp=-5.0, r_tn=0.25, r_fn=-7.0)
    assert out.item() == expected


def test_eq2_paper_defaults_penalise_fp_and_fn():
    w = T_([True, True, False, False])
    g = T_([True, False, False, True])
    assert sdv_route_reward(w, g).tolist() == pytest.approx([1.0, -1.0, 0.1, -1.0])


def _sample(reach, route, future, valid):
    b = reach.shape[0]
    return TensorDict(
        {keys.REACHABLE_MASK: reach, keys.ROUTE_MASK: route, keys.FUTURE: future, keys.FUTURE_VALID: valid},
        batch_size=[b],
    )


def _quadrant_masks():
    """Actor 0: reach = x >= 0 (forward half), route = y >= 0 (left half). Pixel centres never on an edge."""
    nx, ny = GRID.shape
    reach = torch.zeros(1, nx, ny, dtype=torch.bool)
    route = torch.zeros(1, nx, ny, dtype=torch.bool)
    reach[:, nx // 2 :] = True
    route[:, :, ny // 2 :] = True
    return reach, route


# points in the four quadrants: (reach, route) = (1,1), (1,0), (0,1), (0,0)
QUADRANTS = {
    (True, True): (5.0, 2.0),
    (True, False): (5.0, -2.0),
    (False, True): (-5.0, 2.0),
    (False, False): (-5.0, -2.0),
}


def test_prior_reward_matches_eq1_plus_eq2_in_every_case():
    reach, route = _quadrant_masks()
    cfg = PriorRewardConfig(
        r_d=2.0, r_tp=3.0, r_fp=-5.0, r_tn=0.25, r_fn=-7.0, reach_weight=1.0, route_weight=0.5
    )
    reward = PriorReward(grid=GRID, config=cfg)
    cases = [(w, g) for w in QUADRANTS for g in QUADRANTS]  # 16 (waypoint, ground truth) combinations
    future = T_([[QUADRANTS[g] for _, g in cases]])  # [1, 16, 2]
    waypoints = T_([[[QUADRANTS[w] for w, _ in cases]]] * 3)  # [S=3, 1, 16, 2]
    out = reward(waypoints, _sample(reach, route, future, torch.ones(1, 16, dtype=torch.bool)))
    assert out.shape == (3, 1, 16)
    for i, (w, g) in enumerate(cases):
        eq1 = reachable_lanes_reward(T_(w[0]), T_(g[0]), 2.0)
        eq2 = sdv_route_reward(T_(w[1]), T_(g[1]), 3.0, -5.0, 0.25, -7.0)
        assert out[:, 0, i].tolist() == pytest.approx([float(eq1 + 0.5 * eq2)] * 3), (w, g)
    assert reward.counts.waypoints == 48 and reward.counts.out_of_extent == 0


def test_unlogged_ground_truth_earns_nothing():
    reach, route = _quadrant_masks()
    future = T_([[QUADRANTS[(True, True)], QUADRANTS[(False, False)]]])
    valid = T_([[False, False]])
    wp = T_([[QUADRANTS[(True, True)], QUADRANTS[(True, True)]]])[None]
    assert PriorReward(grid=GRID)(wp, _sample(reach, route, future, valid)).abs().sum() == 0


@pytest.mark.parametrize("treatment", ["ignore", "outside"])
def test_out_of_extent_waypoints_are_configurable_and_counted(treatment):
    reach, route = _quadrant_masks()
    future = T_([[QUADRANTS[(True, True)], QUADRANTS[(False, False)]]])  # gt: in both / in neither
    wp = T_([[[50.0, 0.0], [0.0, -80.0]]])  # both waypoints outside the 20 m x 10 m extent
    reward = PriorReward(grid=GRID, config=PriorRewardConfig(out_of_extent=treatment))
    out = reward(wp, _sample(reach, route, future, torch.ones(1, 2, dtype=torch.bool)))
    # "outside": treated as outside both masks -> Eq.1 -1 + Eq.2 false negative -1 ; true negative +0.1
    expected = [0.0, 0.0] if treatment == "ignore" else [-2.0, 0.1]
    assert out[0].tolist() == pytest.approx(expected)
    assert reward.counts.out_of_extent == 2 and reward.counts.waypoints == 2
    reward.counts.reset()
    assert reward.counts.waypoints == 0


def test_bad_reward_input_raises():
    reach, route = _quadrant_masks()
    sample = _sample(reach, route, torch.zeros(1, 2, 2), torch.ones(1, 2, dtype=torch.bool))
    reward = PriorReward(grid=GRID)
    with pytest.raises(ValueError, match="NaN"):
        reward(T_([[[np.nan, 0.0], [0.0, 0.0]]]), sample)
    with pytest.raises(ValueError, match="waypoints must be"):
        reward(torch.zeros(1, 3, 2), sample)
    with pytest.raises(ValueError, match="masks must be"):
        PriorReward(grid=RasterGrid())(torch.zeros(1, 2, 2), sample)
    with pytest.raises(ValueError, match="out_of_extent"):
        PriorRewardConfig(out_of_extent="clip")


def test_reward_random_batch_matches_per_waypoint_reference():
    g = torch.Generator().manual_seed(0)
    nx, ny = GRID.shape
    b, t, s = 4, 11, 7
    reach = torch.rand(b, nx, ny, generator=g) > 0.5
    route = torch.rand(b, nx, ny, generator=g) > 0.5
    future = (torch.rand(b, t, 2, generator=g) - 0.5) * T_([24.0, 12.0])  # some outside the extent
    valid = torch.rand(b, t, generator=g) > 0.2
    wp = (torch.rand(s, b, t, 2, generator=g) - 0.5) * T_([24.0, 12.0])
    out = PriorReward(grid=GRID)(wp, _sample(reach, route, future, valid))

    def look(mask, p):
        i, j = int(np.floor((float(p[0]) + 10) / 0.5)), int(np.floor((float(p[1]) + 5) / 0.5))
        return (0 <= i < nx and 0 <= j < ny), (0 <= i < nx and 0 <= j < ny and bool(mask[i, j]))

    for si in range(s):
        for bi in range(b):
            for ti in range(t):
                w_in, w_reach = look(reach[bi], wp[si, bi, ti])
                _, w_route = look(route[bi], wp[si, bi, ti])
                g_in, g_reach = look(reach[bi], future[bi, ti])
                _, g_route = look(route[bi], future[bi, ti])
                known = g_in and bool(valid[bi, ti])
                expected = 0.0
                if w_in:
                    expected += float(reachable_lanes_reward(T_(w_reach), T_(g_reach and known)))
                    if known:
                        expected += float(sdv_route_reward(T_(w_route), T_(g_route)))
                assert out[si, bi, ti].item() == pytest.approx(expected, abs=1e-6)


@pytest.mark.slow
def test_compiled_reward_agrees_with_eager():
    g = torch.Generator().manual_seed(1)
    nx, ny = GRID.shape
    reach, route = torch.rand(3, nx, ny, generator=g) > 0.5, torch.rand(3, nx, ny, generator=g) > 0.5
    sample = _sample(
        reach, route, torch.randn(3, 11, 2, generator=g) * 4, torch.ones(3, 11, dtype=torch.bool)
    )
    wp = torch.randn(5, 3, 11, 2, generator=g) * 6
    compiled = PriorReward(grid=GRID, compile=True)
    torch.testing.assert_close(compiled(wp, sample), PriorReward(grid=GRID)(wp, sample))
    # another sample count, and no sample dim at all (a recompile with dynamic shapes)
    for points in (wp[:2], wp[0]):
        torch.testing.assert_close(compiled(points, sample), PriorReward(grid=GRID)(points, sample))


def test_sample_field_is_exact_at_pixel_centres_and_bilinear_between():
    g = torch.Generator().manual_seed(2)
    field = torch.rand(2, *GRID.shape, generator=g, dtype=torch.float64)
    centres = GRID.pixel_centers(torch.float64)
    pts = torch.stack([centres[3, 4], centres[10, 7], centres[[3, 4], [3, 3]].mean(0)])[
        None, :, :
    ]  # [1, 3, 2]
    pts = pts.expand(2, 3, 2)[None]  # [S=1, B=2, T=3, 2]
    out = sample_field(field, pts, GRID)
    assert out.shape == (1, 2, 3)
    torch.testing.assert_close(out[0, :, 0], field[:, 3, 4])
    torch.testing.assert_close(out[0, :, 1], field[:, 10, 7])
    torch.testing.assert_close(out[0, :, 2], 0.5 * (field[:, 3, 3] + field[:, 4, 3]))


def _lane_fields():
    """The left lane of a two-lane road as the reachable set, in the frame of an actor on it at x = 30."""
    graph = two_lane_road(MarkType.SOLID_WHITE, MarkType.SOLID_WHITE)
    pose = np.array([30.0, LANE_WIDTH / 2, 0.0])
    mask = lane_mask(graph, [1], pose, GRID)
    return mask, reachable_distance_field(mask, GRID), centerline_distance_field(graph, [1], pose, GRID)


def test_distance_fields_have_the_closed_form_values():
    mask, reach_d, centre_d = _lane_fields()
    # actor frame: lane 1 spans y in [-1.75, 1.75]; its centerline is y = 0
    assert mask[:, 6:14].all() and not mask[:, :6].any() and not mask[:, 14:].any()  # y centres -1.75 .. 1.75
    assert (reach_d[mask] == 0).all()
    centres_y = GRID.pixel_centers().numpy()[0, :, 1]
    # pixel-centre distances: outside, to the nearest inside pixel centre (the edge pixels at y = +-1.75)
    np.testing.assert_allclose(reach_d[20, 18], abs(centres_y[18]) - 1.75, atol=1e-3)
    np.testing.assert_allclose(centre_d[20], np.abs(centres_y), atol=0.26)  # within half a pixel


def test_relaxation_gradients_point_back_toward_the_lanes():
    mask, reach_d, centre_d = _lane_fields()
    reach_mask = torch.from_numpy(mask)[None]
    b = 1
    sample = TensorDict(
        {
            keys.REACHABLE_MASK: reach_mask,
            keys.ROUTE_MASK: reach_mask,
            keys.REACHABLE_DISTANCE: torch.from_numpy(reach_d)[None],
            keys.CENTERLINE_DISTANCE: torch.from_numpy(centre_d)[None],
            keys.FUTURE: torch.zeros(b, 4, 2),  # the ground truth stays on the lane
            keys.FUTURE_VALID: torch.ones(b, 4, dtype=torch.bool),
        },
        batch_size=[b],
    )
    # waypoints left and right of the lane, and (for the centerline relaxation) on the lane off-centre
    wp = torch.tensor([[[[2.0, 3.6], [5.0, -4.1], [1.0, 1.1], [-3.0, -1.2]]]], requires_grad=True)
    for key, rows in ((keys.REACHABLE_DISTANCE, [0, 1]), (keys.CENTERLINE_DISTANCE, [0, 1, 2, 3])):
        loss = RelaxedPriorLoss(field_key=key, grid=GRID)(wp, sample)
        (grad,) = torch.autograd.grad(loss.sum(), wp)
        for r in rows:
            toward_lane = -np.sign(wp[0, 0, r, 1].item())  # the centerline is at y = 0
            step = -grad[0, 0, r]  # gradient descent direction on the loss
            assert step[1].item() * toward_lane > 0, (key, r, grad[0, 0, r])
            assert abs(step[0].item()) < 1e-6 + 0.2 * abs(step[1].item())  # mostly lateral
        if key == keys.REACHABLE_DISTANCE:
            assert grad[0, 0, 2:].abs().max() == 0  # inside the lane: zero loss, zero gradient
