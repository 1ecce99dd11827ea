"""The one-step environments (``envs``) and the Eq. 1 reward they default to, on hand-built lane masks.

Grid: 1 m pixels over x in [-10, 40), y in [-10, 10) (``lane_samples.GRID``); a point's pixel is read off
its coordinates, so every expected reward below is worked out by hand in the comments.
"""

from __future__ import annotations

import doctest
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from lane_samples import GRID, lane_mask, make_sample, straight_future, two_lane_samples
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import GymEnv
from torchrl.envs.utils import check_env_specs

import envs
import envs.gym_env
import envs.prior_forecast
from envs import GYM_ID, PriorForecastEnv, PriorForecastGymEnv, broadcast_to_samples
from rl_prior import keys
from rl_prior.grid import RasterGrid
from rl_prior.rewards import REACHABLE_LANES_ONLY, PriorReward, PriorRewardConfig, reachable_lanes_reward

T = 6

# Hand-worked actions for the two actors of ``two_lane_samples`` and their waypoint rewards.
# actor 0: lane y in [-2, 2); ground truth (2.5 t, 0) all inside.
#   (0,0) in +1 | (2.5,1.5) in +1 | (5,2.5) out -1 | (7.5,-2.5) out -1 | (45,0) off the grid -1 | (10,0) in +1
# actor 1: the lane plus a turn lane x in [10,14), y in [2,10); ground truth (12 t, 0): inside for t <= 3,
#   off the grid at t=4 (x=48), not logged at t=5.
#   (0,0) +1 | (12,5) turn lane +1 | (24,5) out -1 | (36,0) +1 | (0,0) gt outside: 0 | (12,5) gt invalid: 0
HAND_ACTION = torch.tensor(
    [
        [[0.0, 0.0], [2.5, 1.5], [5.0, 2.5], [7.5, -2.5], [45.0, 0.0], [10.0, 0.0]],
        [[0.0, 0.0], [12.0, 5.0], [24.0, 5.0], [36.0, 0.0], [0.0, 0.0], [12.0, 5.0]],
    ]
)
HAND_WAYPOINT_REWARD = torch.tensor([[1.0, 1.0, -1.0, -1.0, -1.0, 1.0], [1.0, 1.0, -1.0, 1.0, 0.0, 0.0]])
# the logged futures themselves: +1 wherever the ground truth is inside (actor 1: t <= 3)
GT_WAYPOINT_REWARD = torch.tensor([[1.0] * 6, [1.0, 1.0, 1.0, 1.0, 0.0, 0.0]])


class ConstantVelocity(nn.Module):
    """Extrapolates the last history step: exactly the logged future of ``lane_samples``' actors."""

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        position, velocity = history[..., -1, :2], history[..., -1, :2] - history[..., -2, :2]
        t = torch.arange(T, dtype=history.dtype).view(T, 1)
        return position.unsqueeze(-2) + t * velocity.unsqueeze(-2)


def constant_velocity_policy() -> TensorDictModule:
    return TensorDictModule(ConstantVelocity(), in_keys=[keys.HISTORY], out_keys=[keys.ACTION])


class RecordingReward:
    """The default reward, recording what it was called with (to see that S copies are never made)."""

    def __init__(self) -> None:
        self.inner = PriorReward(GRID, REACHABLE_LANES_ONLY)
        self.calls: list[tuple[torch.Size, torch.Size, int]] = []

    def __call__(self, waypoints: torch.Tensor, sample: TensorDict) -> torch.Tensor:
        mask = sample.get(keys.REACHABLE_MASK)
        self.calls.append((waypoints.shape, sample.batch_size, mask.untyped_storage().data_ptr()))
        return self.inner(waypoints, sample)


@pytest.fixture
def sample() -> TensorDict:
    return two_lane_samples(T)


@pytest.fixture
def env(sample: TensorDict) -> PriorForecastEnv:
    return PriorForecastEnv(sample, T=T, grid=GRID, seed=0)


# ---- the reward (paper Eq. 1) -----------------------------------------------------------------------
def test_eq1_truth_table() -> None:
    inside = torch.tensor([True, False, True, False])
    gt_inside = torch.tensor([True, True, False, False])
    assert torch.equal(reachable_lanes_reward(inside, gt_inside, r_d=2.0), torch.tensor([2.0, -2.0, 0.0, 0.0]))


def test_reachable_lanes_reward_by_hand_any_leading_shape(sample: TensorDict) -> None:
    reward = PriorReward(GRID, PriorRewardConfig(r_d=0.5, route_weight=0.0))
    assert torch.equal(reward(HAND_ACTION, sample), 0.5 * HAND_WAYPOINT_REWARD)
    stacked = torch.stack([HAND_ACTION, sample.get(keys.FUTURE)])  # [S=2, B, T, 2]
    assert torch.equal(reward(stacked, sample), 0.5 * torch.stack([HAND_WAYPOINT_REWARD, GT_WAYPOINT_REWARD]))


# ---- PriorForecastEnv: values and shapes ----------------------------------------------------------
def test_step_rewards_by_hand(env: PriorForecastEnv, sample: TensorDict) -> None:
    td = env.reset(sample)
    assert not td.get(keys.DONE).any() and not td.get(keys.TERMINATED).any()
    out = env.step(td.set(keys.ACTION, HAND_ACTION)).get("next")
    assert torch.equal(out.get(keys.WAYPOINT_REWARD), HAND_WAYPOINT_REWARD)
    assert torch.equal(out.get(keys.REWARD), torch.tensor([[0.0], [2.0]]))
    assert out.get(keys.DONE).all() and out.get(keys.TERMINATED).all()
    assert out.get(keys.DONE).shape == (2, 1)
    # the observation is passed through, not copied
    assert out.get(keys.HISTORY).data_ptr() == sample.get(keys.HISTORY).data_ptr()


def test_samples_are_broadcast_not_copied(sample: TensorDict) -> None:
    recorder = RecordingReward()
    env = PriorForecastEnv(sample, T=T, grid=GRID, reward=recorder, seed=0)
    S = 3
    actions = torch.stack([HAND_ACTION, sample.get(keys.FUTURE), torch.full((2, T, 2), 100.0)])  # [S, B, T, 2]
    td = broadcast_to_samples(env.reset(sample), actions)
    assert td.batch_size == (S, 2) and td.get(keys.REACHABLE_MASK).stride(0) == 0
    recorder.calls.clear()
    out = env.step(td).get("next")
    # s=2 is off the grid everywhere: -1 wherever the ground truth is inside
    expected = torch.stack([HAND_WAYPOINT_REWARD, GT_WAYPOINT_REWARD, -GT_WAYPOINT_REWARD])
    assert torch.equal(out.get(keys.WAYPOINT_REWARD), expected)
    assert torch.equal(out.get(keys.REWARD), expected.sum(-1, keepdim=True))
    assert out.get(keys.DONE).shape == (S, 2, 1)
    # one reward call, on the [B] per-actor sample, reading the original mask storage
    mask_ptr = sample.get(keys.REACHABLE_MASK).untyped_storage().data_ptr()
    assert recorder.calls == [(torch.Size([S, 2, T, 2]), torch.Size([2]), mask_ptr)]


def test_samples_that_differ_along_leading_dim(sample: TensorDict, env: PriorForecastEnv) -> None:
    # [2, B]: row 1 holds the actors swapped, so it is not a broadcast and must be evaluated as such
    td = torch.stack([sample, sample[torch.tensor([1, 0])]])
    td.set(keys.ACTION, HAND_ACTION.expand(2, 2, T, 2))
    out = env.step(env.reset(td)).get("next")
    row1 = env.step(env.reset(sample[torch.tensor([1, 0])]).set(keys.ACTION, HAND_ACTION))["next", keys.WAYPOINT_REWARD]
    assert torch.equal(out.get(keys.WAYPOINT_REWARD), torch.stack([HAND_WAYPOINT_REWARD, row1]))
    assert not torch.equal(row1, HAND_WAYPOINT_REWARD)


def test_single_actor_batch(env: PriorForecastEnv, sample: TensorDict) -> None:
    td = env.reset(sample[1])
    assert td.batch_size == ()
    out = env.step(td.set(keys.ACTION, HAND_ACTION[1])).get("next")
    assert torch.equal(out.get(keys.WAYPOINT_REWARD), HAND_WAYPOINT_REWARD[1])
    assert out.get(keys.REWARD).shape == (1,) and out.get(keys.REWARD).item() == 2.0


def test_policy_observes_only_the_context(env: PriorForecastEnv) -> None:
    observed = set(env.observation_spec.keys(True, True))
    assert observed == {keys.HISTORY, keys.HISTORY_VALID, keys.RASTER}
    carried = set(env.state_spec.keys(True, True))
    assert {keys.FUTURE, keys.FUTURE_VALID, keys.REACHABLE_MASK, keys.TRACK_INDEX} == carried
    assert set(env.full_reward_spec.keys()) == {keys.REWARD, keys.WAYPOINT_REWARD}
    assert env.reward_key == keys.REWARD
    assert env.action_spec.shape == (T, 2)


@pytest.mark.parametrize("batch", ["none", "B", "SB"])
def test_check_env_specs(env: PriorForecastEnv, sample: TensorDict, batch: str) -> None:
    # "both": also rollouts that go on past done, where reset() draws fresh actors from the example sample
    if batch == "none":  # reset() draws one actor from the example sample
        check_env_specs(env, seed=0, break_when_any_done="both")
        return
    td = env.reset(sample)
    if batch == "SB":
        td = broadcast_to_samples(td, torch.randn(5, 2, T, 2))
    check_env_specs(env, tensordict=td, break_when_any_done="both")


def test_rollout_with_a_policy(env: PriorForecastEnv, sample: TensorDict) -> None:
    # constant velocity reproduces the logged futures: actor 0 scores all 6 waypoints, actor 1 the 4 in reach
    rollout = env.rollout(3, constant_velocity_policy(), tensordict=sample)
    assert rollout.batch_size == (2, 1)  # one step, then done
    assert torch.equal(rollout["next", keys.REWARD], torch.tensor([[[6.0]], [[4.0]]]))
    assert torch.equal(rollout["next", keys.WAYPOINT_REWARD][:, 0], GT_WAYPOINT_REWARD)


def test_reset_without_sample_draws_seeded_actors(sample: TensorDict) -> None:
    def draws(seed: int) -> list[int]:
        env = PriorForecastEnv(sample, T=T, grid=GRID, seed=seed)
        return [int(env.reset().get(keys.TRACK_INDEX)) for _ in range(40)]

    assert draws(1) == draws(1)
    assert set(draws(1)) == {0, 1}  # both actors drawn (all-equal has probability 2^-39)
    env = PriorForecastEnv(sample, T=T, grid=GRID, seed=0)
    td = env.reset(TensorDict({}, batch_size=[7]))  # a batch of reset flags only: draw 7 actors
    assert td.batch_size == (7,) and td.get(keys.REACHABLE_MASK).shape == (7, *GRID.shape)


@pytest.mark.parametrize("module", [envs.prior_forecast, envs.gym_env])
def test_docstring_examples_run(module) -> None:
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


# ---- PriorForecastEnv: bad input ------------------------------------------------------------------
@pytest.mark.parametrize(
    ("action", "error", "match"),
    [
        (torch.zeros(2, T, 3), ValueError, r"action must have shape \[2, 6, 2\]"),
        (torch.zeros(2, T + 1, 2), ValueError, r"T=6 waypoints"),
        (torch.zeros(2, T, 2, dtype=torch.int64), TypeError, "floating-point"),
        (
            HAND_ACTION.clone().index_put_((torch.tensor(0), torch.tensor(3)), torch.tensor(float("nan"))),
            ValueError,
            "1 non-finite waypoints",
        ),
        (torch.full((2, T, 2), float("inf")), ValueError, "12 non-finite waypoints"),
    ],
)
def test_bad_actions(env: PriorForecastEnv, sample: TensorDict, action, error, match) -> None:
    td = env.reset(sample)
    td.set(keys.ACTION, action)
    with pytest.raises(error, match=match):
        env.step(td)


def test_missing_action(env: PriorForecastEnv, sample: TensorDict) -> None:
    with pytest.raises(KeyError, match="step needs an 'action' entry"):
        env.step(env.reset(sample))


def test_sample_missing_keys(env: PriorForecastEnv, sample: TensorDict) -> None:
    with pytest.raises(KeyError, match=r"missing keys \['prior.reachable_mask'\]"):
        env.reset(sample.exclude(keys.REACHABLE_MASK))
    td = env.reset(sample).exclude(keys.GROUND_TRUTH).set(keys.ACTION, HAND_ACTION)
    with pytest.raises(KeyError, match=r"missing keys \['ground_truth.future', 'ground_truth.future_valid'\]"):
        env.step(td)
    with pytest.raises(KeyError, match="lacks 'ground_truth.future'"):
        PriorForecastEnv(sample.exclude(keys.FUTURE), T=T, grid=GRID)
    with pytest.raises(KeyError, match="no 'context' entries"):
        PriorForecastEnv(sample.exclude(keys.CONTEXT), T=T, grid=GRID)


def test_t_mismatch(env: PriorForecastEnv, sample: TensorDict) -> None:
    with pytest.raises(ValueError, match=r"T mismatch: 'ground_truth.future' has per-actor shape \(6, 2\)"):
        PriorForecastEnv(sample, T=T + 1, grid=GRID)
    longer = make_sample(sample.get(keys.REACHABLE_MASK), torch.stack([straight_future(T + 1)] * 2))
    with pytest.raises(
        ValueError, match=r"'ground_truth.future' has per-actor shape \(7, 2\), expected \(6, 2\) \(T=6\)"
    ):
        env.reset(longer)


def test_wrong_dtype(env: PriorForecastEnv, sample: TensorDict) -> None:
    as_bytes = sample.clone().set(keys.REACHABLE_MASK, sample.get(keys.REACHABLE_MASK).to(torch.uint8))
    with pytest.raises(TypeError, match="'prior.reachable_mask' has dtype torch.uint8, expected torch.bool"):
        env.reset(as_bytes)


def test_mask_not_on_the_grid(sample: TensorDict) -> None:
    with pytest.raises(ValueError, match=r"'prior.reachable_mask' has per-actor shape \(50, 20\).*\(100, 40\)"):
        PriorForecastEnv(sample, T=T, grid=RasterGrid(-10.0, 40.0, -10.0, 10.0, resolution=0.5))


def test_non_finite_ground_truth(env: PriorForecastEnv, sample: TensorDict) -> None:
    future = sample.get(keys.FUTURE).clone()
    future[1, 5] = float("nan")  # not logged: allowed
    env.reset(sample.clone().set(keys.FUTURE, future))
    future[0, 2] = float("nan")  # logged: refused
    with pytest.raises(ValueError, match="1 non-finite waypoints marked valid"):
        env.reset(sample.clone().set(keys.FUTURE, future))


def test_bad_example_and_bad_reward(sample: TensorDict) -> None:
    with pytest.raises(ValueError, match=r"batch shape \[B\]"):
        PriorForecastEnv(sample[0], T=T, grid=GRID)
    with pytest.raises(ValueError, match=r"returned shape \[2\] for waypoints \[2, 6, 2\]; expected \[2, 6\]"):
        PriorForecastEnv(sample, T=T, grid=GRID, reward=lambda waypoints, s: waypoints[..., 0, 0])
    with pytest.raises(ValueError, match="non-finite waypoint rewards"):
        PriorForecastEnv(sample, T=T, grid=GRID, reward=lambda waypoints, s: waypoints[..., 0] / 0.0)


# ---- the gymnasium env ----------------------------------------------------------------------------
def make_gym(sample: TensorDict, **kwargs) -> gym.Env:
    return gym.make(GYM_ID, samples=sample, T=T, grid=GRID, **kwargs)


def test_gym_registered_on_import() -> None:
    assert GYM_ID == "rl_prior/PriorForecast-v0" and GYM_ID in gym.registry
    envs.register_gym_env()  # idempotent


@pytest.mark.parametrize("actor", [0, 1])
def test_gym_step_rewards_by_hand(sample: TensorDict, actor: int) -> None:
    env = make_gym(sample)
    observation, info = env.reset(seed=0, options={"actor": actor})
    assert info["actor"] == actor and env.observation_space.contains(observation)
    np.testing.assert_array_equal(observation["context"]["history"], sample.get(keys.HISTORY)[actor].numpy())
    assert "ground_truth" not in observation and "prior" not in observation
    _, reward, terminated, truncated, info = env.step(HAND_ACTION[actor].numpy())
    assert isinstance(reward, float) and reward == HAND_WAYPOINT_REWARD[actor].sum().item()
    assert terminated and not truncated
    np.testing.assert_array_equal(info["waypoint_reward"], HAND_WAYPOINT_REWARD[actor].numpy())


def test_gym_shares_the_reward_with_the_torchrl_env(sample: TensorDict) -> None:
    # a custom reward reaches both envs through the same slot and gives the same numbers
    reward = PriorReward(GRID, PriorRewardConfig(r_d=3.0, route_weight=0.0))
    batched = PriorForecastEnv(sample, T=T, grid=GRID, reward=reward)
    expected = batched.step(batched.reset(sample).set(keys.ACTION, HAND_ACTION))["next", keys.REWARD]
    env = make_gym(sample, reward=reward)
    for actor in (0, 1):
        env.reset(options={"actor": actor})
        assert (
            env.step(HAND_ACTION[actor].numpy())[1] == expected[actor].item() == 3.0 * HAND_WAYPOINT_REWARD[actor].sum()
        )


def test_gym_seeded_draws_and_checker(sample: TensorDict) -> None:
    env = make_gym(sample)
    assert env.reset(seed=5)[1]["actor"] == env.reset(seed=5)[1]["actor"]
    assert {env.reset()[1]["actor"] for _ in range(40)} == {0, 1}  # all-equal has probability 2^-39
    with warnings.catch_warnings():
        # the action and observation boxes are unbounded on purpose: any finite trajectory is an action
        warnings.filterwarnings("ignore", message=r".*Box (action|observation) space (minimum|maximum) value is")
        check_env(env.unwrapped, skip_render_check=True)


def test_gym_bad_input(sample: TensorDict) -> None:
    env = PriorForecastGymEnv(sample, T=T, grid=GRID)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros((T, 2), np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \[6, 2\]"):
        env.step(np.zeros((T, 3), np.float32))
    with pytest.raises(ValueError, match="1 non-finite waypoints"):
        env.step(np.array([[0.0, np.nan]] + [[0.0, 0.0]] * (T - 1), np.float32))
    with pytest.raises(IndexError, match=r"options\['actor'\]=2 out of range for 2 samples"):
        env.reset(options={"actor": 2})
    env.reset(seed=0)
    env.step(np.zeros((T, 2), np.float32))
    with pytest.raises(RuntimeError, match="call reset"):  # one step per episode
        env.step(np.zeros((T, 2), np.float32))
    with pytest.raises(ValueError, match="T mismatch"):
        PriorForecastGymEnv(sample, T=T - 1, grid=GRID)


def test_torchrl_gymenv_wraps_it(sample: TensorDict) -> None:
    env = GymEnv(GYM_ID, samples=sample, T=T, grid=GRID)
    env.set_seed(0)
    check_env_specs(env, seed=0)
    # the wrapped observation keys are rl_prior.keys': the TorchRL policy module runs unchanged
    rollout = env.rollout(3, constant_velocity_policy())
    assert rollout.batch_size == (1,) and rollout["next", keys.TERMINATED].all()
    speed = (rollout[keys.HISTORY][0, -1, 0] - rollout[keys.HISTORY][0, -2, 0]).item()
    expected = {2.5: 6.0, 12.0: 4.0}[speed]  # actor 0 or actor 1 of two_lane_samples
    assert rollout["next", keys.REWARD].item() == expected
    assert rollout["next", keys.REWARD].dtype == torch.float32


def test_lane_mask_helper_matches_the_grid() -> None:
    # the test fixture itself: a 4 m lane centred on y=0 covers pixel columns 8..11 on every row
    mask = lane_mask([(-10, 40, -2, 2)])
    assert mask.shape == GRID.shape and mask.sum() == 50 * 4 and mask[:, 8:12].all()
