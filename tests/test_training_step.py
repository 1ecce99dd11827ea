"""The training step on real simulator samples, fast: every experiment config runs a few steps, an int8-raster
cache trains, a TorchRL collector drives the same step, and the predictor runs through gymnasium and TorchRL's
``GymEnv`` (whatever the policy reads is observation)."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

import envs
from envs import PriorForecastEnv
from rl_prior import keys
from rl_prior.distributions import TrajectoryMixture
from rl_prior.models import POLICY_IN_KEYS, make_actor
from rl_prior.objectives import EstimatorConfig, PriorPolicyGradientLoss, policy_gradient_surrogate
from rl_prior.paths import REPO_ROOT
from rl_prior.rewards import PriorReward
from rl_prior.training.build import build_env, build_policy
from rl_prior.training.data import build_data
from rl_prior.training.loop import train

EXPERIMENTS = sorted(p.stem for p in (REPO_ROOT / "configs" / "experiment").glob("*.yaml"))
TERMS = {  # the loss terms each kind of experiment must log
    "none": {"loss_symmetric"},
    "reinforce": {"loss_symmetric", "loss_prior", "reward_mean", "estimator_variance"},
    "relaxed": {"loss_symmetric", "loss_relaxed"},
    "reconstruction": {"loss_symmetric", "loss_reconstruction"},
}


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_config_runs_a_few_steps(tiny_config, experiment: str) -> None:
    # Rao-Blackwell with a leave-one-out baseline needs 2 samples per mode, and its logged variance 2 per half
    samples = ["objective.estimator.num_samples=64"] if "rao_blackwell" in experiment else []
    cfg = tiny_config(f"experiment={experiment}", "optim.steps=2", "log_every=1", "evaluate=false", *samples)
    result = train(cfg)
    assert result.steps == 2 and len(result.history) == 2
    expected = set(TERMS[cfg.objective.prior])
    if cfg.objective.estimator.baseline == "critic" and cfg.objective.prior == "reinforce":
        expected.add("loss_value")
    for row in result.history:
        assert expected <= set(row), (experiment, sorted(row))
        assert all(math.isfinite(v) for v in row.values()), row
    if cfg.objective.prior == "reinforce":  # Eq. 2 on or off as the row says: the reward is bounded by it
        t = cfg.model.num_waypoints
        bound = t * (cfg.objective.reward.r_d + cfg.objective.reward.route_weight * cfg.objective.reward.r_tp)
        assert all(abs(row["reward_mean"]) <= bound for row in result.history)


def test_int8_raster_cache_trains(tiny_config) -> None:
    cfg = tiny_config(
        "experiment=reinforce_reach_route", "data.samples.raster_dtype=int8", "optim.steps=2", "evaluate=false"
    )
    data = build_data(cfg, progress=False)
    assert data.samples.samples.layout["raster_dtype"] == "int8"  # stored compactly ...
    batch = data.samples[data.train_index[:4]]
    assert batch.get(keys.RASTER).dtype == torch.float16  # ... and decoded by SampleDataset
    assert batch.get(keys.RASTER).abs().max() <= 1.0
    result = train(cfg)
    assert result.steps == 2 and all(math.isfinite(row["loss"]) for row in result.history)


@pytest.fixture
def run_data(tiny_config):  # noqa: ANN201
    cfg = tiny_config("experiment=reinforce_reach_route")
    return cfg, build_data(cfg, progress=False)


def test_a_torchrl_collector_drives_the_same_step(run_data) -> None:
    """A TorchRL ``Collector`` runs env.reset -> policy -> env.step; the prior loss on its batch is the
    surrogate of the actions it collected and the rewards the env gave them."""
    from torchrl.collectors import Collector

    cfg, data = run_data
    b = 8
    example = data.samples[data.train_index[:32]]
    policy = build_policy(cfg, example)
    reward = PriorReward(data.grid, cfg.objective.reward)
    env = PriorForecastEnv(example, T=cfg.model.num_waypoints, grid=data.grid, reward=reward, batch_size=(b,), seed=0)
    actor = make_actor(policy)
    collector = Collector(env, actor, frames_per_batch=b, total_frames=b, auto_register_policy_transforms=False)
    batch = next(iter(collector))  # [B, 1]: one step per actor
    collector.shutdown()
    stepped = batch[:, 0].unsqueeze(0)  # [S=1, B]: one sample per actor
    action, rewards = stepped.get(keys.ACTION), stepped.get(("next", keys.WAYPOINT_REWARD))
    assert action.shape == (1, b, cfg.model.num_waypoints, 2)
    assert torch.equal(rewards[0], reward(action[0], stepped[0].select(keys.PRIOR, keys.GROUND_TRUTH)))
    config = EstimatorConfig(num_samples=1, baseline="none")
    loss = PriorPolicyGradientLoss(config, gamma=1.0)
    out = loss(stepped)
    # the collector's data carries no graph: recompute the mixture from the same observations
    params = policy(stepped[0].select(*POLICY_IN_KEYS))
    dist = TrajectoryMixture(*(params.get(k) for k in keys.MIXTURE_PARAMS))
    torch.testing.assert_close(out["loss_prior"], policy_gradient_surrogate(dist, action, rewards, config))
    with_graph = stepped.clone(False)
    for key in keys.MIXTURE_PARAMS:
        with_graph.set(key, params.get(key).unsqueeze(0))
    (grad,) = torch.autograd.grad(loss(with_graph)["loss_prior"], params.get(keys.LOC))
    assert torch.isfinite(grad).all() and grad.abs().sum() > 0


def _samples(data, n: int = 6) -> TensorDict:  # noqa: ANN001
    return data.samples[data.train_index[:n]]


def test_make_policy_runs_through_gym_make(run_data) -> None:
    cfg, data = run_data
    samples = _samples(data)
    policy = build_policy(cfg, samples)
    env = gym.make(envs.GYM_ID, samples=samples, T=cfg.model.num_waypoints, grid=data.grid)
    observation, info = env.reset(seed=0)
    assert "ground_truth" not in observation and "prior" not in observation
    td = TensorDict(
        {
            (group, name): torch.as_tensor(value)
            for group, entries in observation.items()
            for name, value in entries.items()
        },
        batch_size=[],
    )
    assert set(POLICY_IN_KEYS) <= set(td.keys(True, True))  # whatever the policy reads is observed
    out = policy(td)  # one unbatched actor
    expected = policy(samples[info["actor"] : info["actor"] + 1].select(*POLICY_IN_KEYS))
    torch.testing.assert_close(out.get(keys.LOC), expected.get(keys.LOC)[0])
    trajectory = TrajectoryMixture(*(out.get(k) for k in keys.MIXTURE_PARAMS)).mean
    _, reward, terminated, _, step_info = env.step(trajectory.detach().numpy())
    assert terminated and math.isfinite(reward) and step_info["waypoint_reward"].shape == (cfg.model.num_waypoints,)


def test_make_actor_runs_through_torchrl_gymenv(run_data) -> None:
    from torchrl.envs import GymEnv

    cfg, data = run_data
    samples = _samples(data)
    actor = make_actor(build_policy(cfg, samples))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*Box (action|observation) space (minimum|maximum) value is")
        env = GymEnv(envs.GYM_ID, samples=samples, T=cfg.model.num_waypoints, grid=data.grid)
    td = env.reset()
    assert set(POLICY_IN_KEYS) <= set(td.keys(True, True))
    td = env.step(actor(td))
    assert td.get(keys.ACTION).shape == (cfg.model.num_waypoints, 2)
    assert td.get(("next", "done")).all() and torch.isfinite(td.get(("next", "reward"))).all()


def test_gym_make_without_samples_is_a_clear_error() -> None:
    with pytest.raises(TypeError, match="samples must be a TensorDict of per-actor samples"):
        gym.make(envs.GYM_ID, samples=None, T=11)


def test_nan_history_at_reset_names_the_key(run_data) -> None:
    cfg, data = run_data
    samples = _samples(data).clone()
    env = build_env(cfg, samples, data.grid)
    samples.get(keys.HISTORY)[2, -1, 0] = float("nan")
    with pytest.raises(ValueError, match=r"'context\.history' has non-finite values .* for 1 actor"):
        env.reset(samples)
    assert np.isnan(samples.get(keys.HISTORY)[2, -1, 0].item())


def test_eval_reads_batches_through_the_dataset(run_data) -> None:
    _, data = run_data
    assert Path(data.cache_path).is_dir()
    assert len(data.samples) == len(data.train_index) + len(data.val_index) == len(data.scene_of)


def test_the_readme_library_snippet_runs(run_data) -> None:
    """README's "As a library" block, executed on real samples with the predictor: it is the loop's step."""
    cfg, data = run_data
    text = (REPO_ROOT / "README.md").read_text()
    block = text.split("## As a library", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]
    sample = _samples(data)
    policy = build_policy(cfg, sample)
    namespace = {"sample": sample, "grid": data.grid, "policy": policy}
    exec(compile(block, "README.md", "exec"), namespace)  # noqa: S102
    losses = namespace["objective"](namespace["actors"], namespace["stepped"])
    assert {"loss_symmetric", "loss_prior"} <= set(losses.keys())
    assert all(p.grad is not None for p in policy.parameters() if p.requires_grad)
