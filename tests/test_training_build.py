"""From a config to the objects of a run: the schema is the library's frozen configs, each experiment builds
the losses its row names, reward signs live in one place, bad values fail by name."""

from __future__ import annotations

import pytest
import torch
from omegaconf.errors import ConfigKeyError

from envs import PriorForecastEnv
from rl_prior import keys
from rl_prior.config import TrainConfig, schema, to_container
from rl_prior.models import RECONSTRUCTION_LOGITS, ModelConfig
from rl_prior.objectives import EstimatorConfig, MTPLoss, PriorPolicyGradientLoss
from rl_prior.objectives.relaxed import ReconstructionLoss, RelaxedPriorObjective
from rl_prior.rewards import PriorReward, PriorRewardConfig
from rl_prior.training.build import build_env, build_objective, build_policy, model_config
from rl_prior.training.data import build_data


def test_schema_sections_are_the_library_configs(tiny_config) -> None:
    cfg = tiny_config("objective.reward.route_weight=0.0", "objective.estimator.baseline=none", "model.sigma_min=0.2")
    assert isinstance(cfg.model, ModelConfig) and cfg.model.sigma_min == 0.2
    assert isinstance(cfg.objective.reward, PriorRewardConfig) and cfg.objective.reward.route_weight == 0.0
    assert isinstance(cfg.objective.estimator, EstimatorConfig) and cfg.objective.estimator.baseline == "none"
    assert to_container(cfg)["objective"]["reward"]["r_fp"] == -1.0  # signed, as the checkpoint stores it


def test_bad_values_fail_in_the_library_configs(tiny_config) -> None:
    with pytest.raises(ValueError, match="r_fn is a penalty"):
        tiny_config("objective.reward.r_fn=1.0")  # a magnitude where a signed penalty is expected
    with pytest.raises(ValueError, match="unknown baseline"):
        tiny_config("objective.estimator.baseline=median")
    with pytest.raises(ConfigKeyError, match="Key 'route' not in 'PriorRewardConfig'"):
        from omegaconf import OmegaConf

        OmegaConf.merge(schema(), {"objective": {"reward": {"route": True}}})
    assert TrainConfig().model == ModelConfig()


@pytest.fixture
def example(tiny_config):  # noqa: ANN201
    cfg = tiny_config()
    data = build_data(cfg, progress=False)
    return data, data.samples[data.train_index[:4]]


@pytest.mark.parametrize(
    ("experiment", "prior", "extra"),
    [
        ("mtp_only", None, []),
        ("reinforce_reach_route", PriorPolicyGradientLoss, []),
        ("estimator_waypoint_critic", PriorPolicyGradientLoss, []),
        ("reachable_mean", None, [RelaxedPriorObjective]),
        ("reconstruction", None, [ReconstructionLoss]),
    ],
)
def test_each_experiment_builds_the_losses_of_its_row(tiny_config, example, experiment, prior, extra) -> None:
    data, sample = example
    cfg = tiny_config(f"experiment={experiment}")
    objective = build_objective(cfg, sample, data.grid)
    assert isinstance(objective.mtp, MTPLoss) and objective.mtp.reduction == "sum"
    assert (objective.prior is None) if prior is None else isinstance(objective.prior, prior)
    assert [type(m) for m in objective.per_actor][1:] == extra
    assert all(m.reduction == "sum" for m in objective.per_actor)
    if objective.prior is not None:
        assert objective.prior.reduction == "sum" and objective.prior.config == cfg.objective.estimator
        assert (objective.prior.critic is not None) == (cfg.objective.estimator.baseline == "critic")
    mcfg = model_config(cfg, sample)
    assert mcfg.reconstruction == (experiment == "reconstruction")  # one switch: objective.prior
    assert (mcfg.num_features, mcfg.history_steps) == tuple(sample.get(keys.HISTORY).shape[-1:-3:-1])
    out = build_policy(cfg, sample)(sample.clone())
    assert (RECONSTRUCTION_LOGITS in out.keys(True)) == (experiment == "reconstruction")


def test_the_env_rewards_with_the_configured_prior(tiny_config, example) -> None:
    data, sample = example
    cfg = tiny_config("experiment=reinforce_reach", "objective.reward.r_d=2.0")
    env = build_env(cfg, sample, data.grid)
    assert isinstance(env, PriorForecastEnv) and isinstance(env.reward_fn, PriorReward)
    assert env.reward_fn.config == PriorRewardConfig(r_d=2.0, route_weight=0.0)
    td = env.reset(sample)
    out = env.step(td.set(keys.ACTION, sample.get(keys.FUTURE).nan_to_num(0.0)))
    rewards = out.get(("next", keys.WAYPOINT_REWARD))
    assert set(rewards.unique().tolist()) <= {-2.0, 0.0, 2.0}


def test_bad_prior_and_relaxed_field_are_named(tiny_config, example) -> None:
    data, sample = example
    with pytest.raises(ValueError, match="objective.prior must be one of"):
        build_objective(tiny_config("objective.prior=magic"), sample, data.grid)
    with pytest.raises(ValueError, match="objective.relaxed_field must be one of"):
        build_objective(tiny_config("objective.prior=relaxed", "objective.relaxed_field=nowhere"), sample, data.grid)
    assert torch.is_tensor(sample.get(keys.FUTURE))
