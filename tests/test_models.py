"""The predictor and the critic: shapes, the mixture's constraints, the actor-frame origin, interaction only
within a scene, independence from batch composition, unbatched input, the reconstruction head."""

from __future__ import annotations

import inspect
import math

import pytest
import torch
from tensordict import TensorDict

from rl_prior import keys
from rl_prior.distributions import SIGMA_MIN, TrajectoryMixture
from rl_prior.models import POLICY_IN_KEYS, RECONSTRUCTION_LOGITS, HistoryCritic, ModelConfig, make_critic, make_policy
from rl_prior.models.encoders import avg_pool_2x2, masked_max
from rl_prior.models.interaction import relative_poses, scene_adjacency

CONFIG = ModelConfig(num_modes=3, num_waypoints=5, num_features=8, history_steps=6, raster_channels=2, width=16,
                     raster_depth=2, interaction_rounds=2)  # fmt: skip
XY = (32, 24)  # raster pixels


def observation(b: int, scenario: list[int], seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    c = CONFIG
    return TensorDict(
        {
            keys.HISTORY: torch.randn(b, c.history_steps, c.num_features, generator=g),
            keys.HISTORY_VALID: torch.ones(b, c.history_steps, dtype=torch.bool),
            keys.NEIGHBOURS: torch.randn(b, 4, c.history_steps, c.num_features, generator=g),
            keys.NEIGHBOURS_VALID: torch.rand(b, 4, c.history_steps, generator=g) > 0.3,
            keys.RASTER: torch.rand(b, c.raster_channels, *XY, generator=g).half(),
            keys.WORLD_POSE: torch.randn(b, 3, generator=g, dtype=torch.float64) * 20,
            keys.SCENARIO_INDEX: torch.tensor(scenario),
            keys.TIME_INDEX: torch.zeros(b, dtype=torch.long),
            # a path curving left from just beside the actor; the last actor has no lane
            keys.LANE_PATH: lane_paths(b, generator=g),
            keys.LANE_PATH_VALID: torch.arange(b) < max(b - 1, 1),
        },
        batch_size=[b],
    )


def lane_paths(b: int, generator: torch.Generator, n: int = 32) -> torch.Tensor:
    """``[b, n, 2]``: arcs of random radius (25-75 m) over 60 m, offset up to 1 m sideways."""
    s = torch.linspace(0, 60, n)
    radius = 25 + 50 * torch.rand(b, 1, generator=generator)
    offset = torch.rand(b, 1, generator=generator) - 0.5
    angle = s / radius
    return torch.stack([radius * torch.sin(angle), radius * (1 - torch.cos(angle)) + offset], -1)


@pytest.fixture
def policy():  # noqa: ANN201
    torch.manual_seed(0)
    return make_policy(CONFIG)


def test_policy_reads_only_observation_and_writes_a_valid_mixture(policy) -> None:
    assert set(policy.in_keys) == set(POLICY_IN_KEYS)
    td = policy(observation(4, [0, 0, 1, 1]))
    k, t = CONFIG.num_modes, CONFIG.num_waypoints
    logits, loc, tril = (td.get(key) for key in keys.MIXTURE_PARAMS)
    assert logits.shape == (4, k) and loc.shape == (4, k, t, 2) and tril.shape == (4, k, t, 2, 2)
    torch.testing.assert_close(loc[..., 0, :], torch.zeros(4, k, 2))  # the present: the actor-frame origin
    assert (tril[..., 0, 1] == 0).all()  # lower triangular
    assert (tril[..., 0, 0] >= CONFIG.sigma_min).all()  # sigma_x = A_00 is floored
    sigma_y = torch.linalg.vector_norm(tril[..., 1, :], dim=-1)
    assert (sigma_y >= CONFIG.sigma_min - 1e-6).all()
    dist = TrajectoryMixture(logits, loc, tril)
    assert torch.isfinite(dist.log_prob(dist.sample())).all()


def test_interaction_stays_within_a_scene(policy) -> None:
    base = observation(4, [0, 0, 1, 1])
    changed = base.clone()
    changed.get(keys.HISTORY)[3] += 5.0  # an actor of scene 1
    a, b = policy(base.clone()).get(keys.LOC), policy(changed).get(keys.LOC)
    torch.testing.assert_close(a[:2], b[:2])  # scene 0 does not see it
    assert not torch.allclose(a[2], b[2])  # its scene-mate does


def test_an_actor_does_not_depend_on_which_other_scenes_share_its_batch(policy) -> None:
    both = observation(4, [0, 0, 1, 1])
    alone = both[:2].clone()
    torch.testing.assert_close(policy(both.clone()).get(keys.LOC)[:2], policy(alone).get(keys.LOC))


def test_one_unbatched_actor_equals_a_batch_of_one(policy) -> None:
    one = observation(1, [7])
    torch.testing.assert_close(policy(one[0].clone()).get(keys.LOC), policy(one.clone()).get(keys.LOC)[0])


def test_reconstruction_head_outputs_a_quarter_resolution_map() -> None:
    td = make_policy(ModelConfig(**{**CONFIG.__dict__, "reconstruction": True}))(observation(2, [0, 1]))
    assert td.get(RECONSTRUCTION_LOGITS).shape == (2, XY[0] // 4, XY[1] // 4)


def test_the_first_raster_layer_pools_bit_for_bit_as_avg_pool2d() -> None:
    """``avg_pool_2x2`` equals ``F.avg_pool2d(x.float(), 2)`` bitwise (checkpoints of ``nn.AvgPool2d(2)``
    load and forecast the same): float16 with signed zeros, subnormals, infinities and NaN, int8, odd sizes
    (the fallback), an empty batch."""
    g = torch.Generator().manual_seed(0)
    x = (torch.randn(5, 2, 32, 24, generator=g) * 1e3).half()
    flat = x.view(-1)
    flat[:8] = torch.tensor([-0.0, -0.0, -0.0, -0.0, 6e-8, -6e-8, float("inf"), float("nan")]).half()
    x[1, 0, :2, :2] = -0.0  # one 2x2 window of -0.0 only: +0.0 out, as avg_pool2d gives
    cases = [x, x[:0], x[..., :31, :], torch.randint(-128, 128, (3, 2, 8, 6), generator=g, dtype=torch.int8)]
    for case in cases:
        got, want = avg_pool_2x2(case), torch.nn.functional.avg_pool2d(case.float(), 2)
        assert got.dtype == torch.float32 and got.shape == want.shape
        assert torch.equal(got.view(torch.int32), want.view(torch.int32)), case.shape


def test_sigma_min_has_one_default() -> None:
    assert ModelConfig().sigma_min == SIGMA_MIN
    for fn in (TrajectoryMixture.from_raw, TrajectoryMixture.raw_to_params):
        assert inspect.signature(fn).parameters["sigma_min"].default == SIGMA_MIN


def test_critic_writes_expected_waypoint_rewards_from_the_history() -> None:
    critic = make_critic(CONFIG)
    td = critic(observation(3, [0, 0, 0]))
    assert td.get("state_value").shape == (3, CONFIG.num_waypoints)
    assert isinstance(critic.module, HistoryCritic)
    with pytest.raises(ValueError, match="expected 6 history steps"):
        critic.module(torch.zeros(2, 5, 4), torch.ones(2, 5, dtype=torch.bool))


def test_relative_poses_closed_form() -> None:
    # actor 1 is 10 m ahead of actor 0 (heading +y) and turned 90 degrees left (heading -x): seen from
    # actor 1, actor 0 is 10 m to its left, turned 90 degrees right
    pose = torch.tensor([[0.0, 0.0, math.pi / 2], [0.0, 10.0, math.pi]], dtype=torch.float64)
    rel = relative_poses(pose)
    expected = torch.tensor([[10 / 50, 0.0, 0.0, 1.0], [0.0, 10 / 50, 0.0, -1.0]], dtype=torch.float64)
    torch.testing.assert_close(torch.stack([rel[0, 1], rel[1, 0]]), expected, atol=1e-12, rtol=0)
    assert torch.equal(scene_adjacency(torch.tensor([3, 3, 4])), torch.tensor([[0, 1, 0], [1, 0, 0], [0, 0, 0]]).bool())


def test_masked_max_ignores_invalid_entries_and_is_zero_when_none_is_valid() -> None:
    x = torch.tensor([[[1.0], [5.0], [3.0]], [[2.0], [9.0], [4.0]]])
    valid = torch.tensor([[True, False, True], [False, False, False]])
    assert masked_max(x, valid, dim=1).flatten().tolist() == [3.0, 0.0]


def test_history_scale_names_the_sample_features_in_order() -> None:
    from rl_prior.data import HISTORY_FEATURES
    from rl_prior.models.encoders import HISTORY_SCALE

    assert tuple(HISTORY_SCALE) == HISTORY_FEATURES


def test_anchors_are_the_means_of_a_zero_head() -> None:
    """With the head's output zeroed, every mode's mean is its anchor: with ``anchor=lane`` the first half of
    the modes follow the lane-following baseline (its own function; constant velocity for the actor without a
    lane) and the rest constant velocity ``v t_k``; with ``constant_velocity`` all of them; with ``none`` the
    present position."""
    from rl_prior.baselines import constant_velocity, lane_constant_velocity

    obs = observation(3, [0, 1, 2])
    times = torch.arange(CONFIG.num_waypoints) * CONFIG.waypoint_dt
    v = obs.get(keys.HISTORY)[:, -1, 4:6]
    cv = times[None, :, None] * v[:, None, :]
    lane = lane_constant_velocity(obs, CONFIG.num_waypoints)
    assert (lane[:2] - cv[:2]).abs().amax() > 0.1 and torch.equal(lane[2], cv[2])  # the lane-less actor: CV
    k = CONFIG.num_modes  # 3: one lane mode (K // 2), two constant-velocity modes
    expected = {
        "lane": torch.stack([lane, cv, cv], 1),
        "constant_velocity": cv[:, None].expand(-1, k, -1, -1),
        "none": torch.zeros(3, k, CONFIG.num_waypoints, 2),
    }
    for anchor, want in expected.items():
        for lane_input in (True, False):
            policy = make_policy(ModelConfig(**{**CONFIG.__dict__, "anchor": anchor, "lane_path_input": lane_input}))
            assert (keys.LANE_PATH in policy.in_keys) == (anchor == "lane" or lane_input)
            last = policy.module.head[-1]
            torch.nn.init.zeros_(last.weight)
            torch.nn.init.zeros_(last.bias)
            loc = policy(obs.clone()).get(keys.LOC)  # [B, K, T, 2]
            torch.testing.assert_close(loc, want)
    torch.testing.assert_close(constant_velocity(obs, CONFIG.num_waypoints), cv)
    with pytest.raises(ValueError, match="model.anchor must be one of"):
        make_policy(ModelConfig(**{**CONFIG.__dict__, "anchor": "lanes"}))
    with pytest.raises(ValueError, match="reads vx, vy"):
        make_policy(ModelConfig(**{**CONFIG.__dict__, "num_features": 4}))
    with pytest.raises(ValueError, match="reads the lane path"):
        make_policy(CONFIG).module(*(obs.get(key) for key in POLICY_IN_KEYS[:-2]))


def test_mode_logits_read_each_modes_trajectory() -> None:
    """With ``score_trajectories``, a mode's logit is a function of the state and its own mean: with the head
    zeroed, modes with the same anchor get the same logit and the lane mode another (where the lane path
    differs from constant velocity: not for the lane-less actor); without it all logits are equal."""
    obs = observation(3, [0, 1, 2])
    for scored in (True, False):
        torch.manual_seed(0)
        policy = make_policy(ModelConfig(**{**CONFIG.__dict__, "score_trajectories": scored}))
        last = policy.module.head[-1]
        torch.nn.init.zeros_(last.weight)
        torch.nn.init.zeros_(last.bias)
        logits = policy(obs.clone()).get(keys.LOGITS)  # [3, K=3]: modes (lane, cv, cv)
        torch.testing.assert_close(logits[:, 1], logits[:, 2])
        torch.testing.assert_close(logits[2, 0], logits[2, 1])  # no lane: the lane mode is constant velocity
        assert ((logits[:2, 0] - logits[:2, 1]).abs() > 1e-6).all() == scored


def test_lane_path_feature_changes_the_forecast_only_through_the_lane() -> None:
    """The lane-path encoder is an input: a different path changes the forecast of a lane actor; for the
    actor without a lane (validity False) the path's values are ignored."""
    torch.manual_seed(0)
    policy = make_policy(ModelConfig(**{**CONFIG.__dict__, "anchor": "constant_velocity"}))
    obs = observation(3, [0, 1, 2])
    other = obs.clone()
    other.set(keys.LANE_PATH, lane_paths(3, torch.Generator().manual_seed(7)))
    a, b = policy(obs.clone()).get(keys.LOC), policy(other).get(keys.LOC)
    assert (a[0] - b[0]).abs().amax() > 1e-4
    torch.testing.assert_close(a[2], b[2])


def test_inputs_are_divided_by_the_history_scale() -> None:
    """The normalised encoder on features x equals the raw encoder on x / HISTORY_SCALE."""
    from rl_prior.models.encoders import HISTORY_SCALE, HistoryEncoder

    torch.manual_seed(0)
    normed, raw = HistoryEncoder(8, 16, 6), HistoryEncoder(8, 16, 6, normalize=False)
    raw.load_state_dict(normed.state_dict())
    x, valid = torch.randn(5, 6, 8) * 10, torch.rand(5, 6) > 0.2
    scale = torch.tensor(list(HISTORY_SCALE.values()))
    torch.testing.assert_close(normed(x, valid), raw(x / scale, valid))
