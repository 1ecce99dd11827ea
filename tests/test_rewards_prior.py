"""Eq. 1 and Eq. 2 case by case, the combined PriorReward against them, the raster edges (one convention for
training, both environments and the metrics), the signs of the config, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from rl_prior import keys
from rl_prior.grid import RasterGrid
from rl_prior.rewards import (
    REACHABLE_LANES_ONLY,
    PriorReward,
    PriorRewardConfig,
    reachable_lanes_reward,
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
    cfg = PriorRewardConfig(r_d=2.0, r_tp=3.0, r_fp=-5.0, r_tn=0.25, r_fn=-7.0, reach_weight=1.0, route_weight=0.5)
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


def test_out_of_extent_waypoints_are_outside_both_masks_and_counted():
    reach, route = _quadrant_masks()
    future = T_([[QUADRANTS[(True, True)], QUADRANTS[(False, False)]]])  # gt: in both / in neither
    wp = T_([[[50.0, 0.0], [0.0, -80.0]]])  # both waypoints outside the 20 m x 10 m extent
    reward = PriorReward(grid=GRID)
    out = reward(wp, _sample(reach, route, future, torch.ones(1, 2, dtype=torch.bool)))
    # outside both masks: Eq. 1 -1 + Eq. 2 false negative -1 where the truth is in both; true negative +0.1
    assert out[0].tolist() == pytest.approx([-2.0, 0.1])
    assert reward.counts.out_of_extent == 2 and reward.counts.waypoints == 2
    reward.counts.reset()
    assert reward.counts.waypoints == 0


EDGE_GRID = RasterGrid(x_min=0.0, x_max=10.0, y_min=-5.0, y_max=5.0, resolution=1.0)  # 10 x 10 pixels


def _edge_sample(t: int) -> TensorDict:
    """Everything reachable; the ground truth at x = 0.5, 1.5, ... m, inside the extent and the lanes."""
    nx, ny = EDGE_GRID.shape
    future = torch.stack([torch.arange(float(t)) % 10 + 0.5, torch.zeros(t)], -1)[None]
    return TensorDict(
        {
            keys.HISTORY: torch.zeros(1, 4, 2),
            keys.REACHABLE_MASK: torch.ones(1, nx, ny, dtype=torch.bool),
            keys.FUTURE: future,
            keys.FUTURE_VALID: torch.ones(1, t, dtype=torch.bool),
            keys.ACTION_LABEL: torch.zeros(1, dtype=torch.long),
        },
        batch_size=[1],
    )


# waypoints just inside and just outside each edge of the extent, the ground truth inside (closed form:
# +r_d inside, -r_d outside, whatever the raster holds beyond its edge)
EDGE_CASES = [
    ((0.0, 0.0), 1.0),  # the lower x edge belongs to the first row
    ((-1e-3, 0.0), -1.0),
    ((9.999, 0.0), 1.0),
    ((10.0, 0.0), -1.0),  # the upper x edge is outside (rows cover [x_min + i res, x_min + (i+1) res))
    ((5.0, -5.0), 1.0),
    ((5.0, -5.001), -1.0),
    ((5.0, 4.999), 1.0),
    ((5.0, 5.0), -1.0),
    ((200.0, 300.0), -1.0),
]


def test_eq1_at_the_raster_edges_is_the_same_for_reward_envs_and_metrics():
    import gymnasium as gym

    import envs
    from envs import PriorForecastEnv
    from rl_prior.metrics.forecasting import per_actor_metrics

    t = len(EDGE_CASES)
    sample = _edge_sample(t)
    r_d = 2.0
    reward = PriorReward(EDGE_GRID, PriorRewardConfig(r_d=r_d, route_weight=0.0))
    points = torch.tensor([p for p, _ in EDGE_CASES])  # [T, 2]: one trajectory through every case
    expected = torch.tensor([r_d * e for _, e in EDGE_CASES])
    torch.testing.assert_close(reward(points[None], sample)[0], expected)  # training's reward
    env = PriorForecastEnv(sample, T=t, grid=EDGE_GRID, reward=reward)  # the TorchRL env
    stepped = env.step(env.reset(sample).set(keys.ACTION, points[None]))
    torch.testing.assert_close(stepped.get(("next", keys.WAYPOINT_REWARD))[0], expected)
    gym_env = gym.make(envs.GYM_ID, samples=sample, T=t, grid=EDGE_GRID)  # the gymnasium env (default Eq. 1)
    gym_env.reset(seed=0)
    info = gym_env.step(points.numpy())[-1]
    np.testing.assert_allclose(info["waypoint_reward"], expected.numpy() / r_d)
    # the metrics: the final lane error counts the 5 s waypoint outside the lanes exactly where Eq. 1 is -r_d
    for i, (_, sign) in enumerate(EDGE_CASES):
        final = sample.clone()
        final.set(keys.FUTURE, sample.get(keys.FUTURE)[:, [i]])
        final.set(keys.FUTURE_VALID, torch.ones(1, 1, dtype=torch.bool))
        fle = per_actor_metrics(points[None, None, [i]], None, final, EDGE_GRID, route=False)["fle"]
        assert fle.item() == (1.0 if sign < 0 else 0.0), EDGE_CASES[i]


def test_reward_signs_live_in_the_config():
    assert PriorRewardConfig().r_fp < 0 and PriorRewardConfig().r_fn < 0  # paper: penalties
    for name in ("r_fp", "r_fn"):
        with pytest.raises(ValueError, match=f"{name} is a penalty"):
            PriorRewardConfig(**{name: 1.0})
    for name in ("r_d", "r_tp", "r_tn", "route_weight"):
        with pytest.raises(ValueError, match=f"{name} is a reward"):
            PriorRewardConfig(**{name: -1.0})
    assert REACHABLE_LANES_ONLY.route_weight == 0.0


def test_reachable_lanes_only_needs_no_route_mask():
    sample = _edge_sample(10).exclude(keys.HISTORY)
    out = PriorReward(EDGE_GRID, REACHABLE_LANES_ONLY)(sample.get(keys.FUTURE)[None], sample)
    assert torch.equal(out, torch.ones(1, 1, 10))
    with pytest.raises(KeyError):
        PriorReward(EDGE_GRID)(sample.get(keys.FUTURE)[None], sample)  # Eq. 2 reads the route mask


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
                _, w_reach = look(reach[bi], wp[si, bi, ti])
                _, w_route = look(route[bi], wp[si, bi, ti])
                g_in, g_reach = look(reach[bi], future[bi, ti])
                _, g_route = look(route[bi], future[bi, ti])
                known = g_in and bool(valid[bi, ti])
                # outside the extent is outside both masks (look gives w_reach = w_route = False there)
                expected = float(reachable_lanes_reward(T_(w_reach), T_(g_reach and known)))
                if known:
                    expected += float(sdv_route_reward(T_(w_route), T_(g_route)))
                assert out[si, bi, ti].item() == pytest.approx(expected, abs=1e-6)


@pytest.mark.slow
def test_compiled_reward_agrees_with_eager():
    g = torch.Generator().manual_seed(1)
    nx, ny = GRID.shape
    reach, route = torch.rand(3, nx, ny, generator=g) > 0.5, torch.rand(3, nx, ny, generator=g) > 0.5
    sample = _sample(reach, route, torch.randn(3, 11, 2, generator=g) * 4, torch.ones(3, 11, dtype=torch.bool))
    wp = torch.randn(5, 3, 11, 2, generator=g) * 6
    compiled = PriorReward(grid=GRID, compile=True)
    torch.testing.assert_close(compiled(wp, sample), PriorReward(grid=GRID)(wp, sample))
    # another sample count, and no sample dim at all (a recompile with dynamic shapes)
    for points in (wp[:2], wp[0]):
        torch.testing.assert_close(compiled(points, sample), PriorReward(grid=GRID)(points, sample))
