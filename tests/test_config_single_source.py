"""Values several layers share are defined once (design issue 21, item 4): every default below is the one
constant, so changing it there changes it everywhere."""

from __future__ import annotations

import inspect

from rl_prior import baselines, constants
from rl_prior.config import ObjectiveSection, TrainConfig
from rl_prior.data.samples import SampleConfig
from rl_prior.distributions import RHO_MAX, TrajectoryMixture
from rl_prior.metrics import NUM_EVAL_SAMPLES
from rl_prior.metrics.evaluation import evaluate_policy
from rl_prior.metrics.figure import plot_actor_forecast, plot_batch_actor
from rl_prior.models.predictor import ModelConfig
from rl_prior.objectives import MTPLoss, PriorPolicyGradientLoss
from rl_prior.objectives.relaxed import RelaxedPriorObjective
from rl_prior.planning.evaluate import evaluate_planning, policy_forecaster
from rl_prior.planning.report import PlanningReport
from rl_prior.planning.scene import scene_from_scenario
from rl_prior.rewards import PriorRewardConfig, reachable_lanes_reward, sdv_route_reward


def _default(fn: object, name: str) -> object:
    return inspect.signature(fn).parameters[name].default


def test_the_forecast_clock_is_one_constant() -> None:
    dt = constants.WAYPOINT_DT
    for where in (
        SampleConfig().waypoint_dt,
        ModelConfig().waypoint_dt,
        _default(baselines.constant_velocity, "waypoint_dt"),
        _default(plot_actor_forecast, "waypoint_dt"),
        _default(plot_batch_actor, "waypoint_dt"),
        _default(evaluate_planning, "waypoint_dt"),
        _default(scene_from_scenario, "waypoint_dt"),
    ):
        assert where == dt
    assert SampleConfig().num_waypoints == ModelConfig().num_waypoints == constants.NUM_WAYPOINTS
    assert SampleConfig().history_steps == ModelConfig().history_steps == constants.HISTORY_STEPS
    assert SampleConfig().history_dt == constants.HISTORY_DT


def test_the_training_config_takes_t_and_dt_from_its_samples() -> None:
    cfg = TrainConfig()
    assert cfg.model.num_waypoints == cfg.data.samples.num_waypoints
    assert cfg.model.waypoint_dt == cfg.data.samples.waypoint_dt


def test_the_model_section_cannot_hold_another_t_than_the_samples() -> None:
    from dataclasses import replace

    import pytest

    from rl_prior.config import DataConfig

    short = TrainConfig(data=DataConfig(samples=SampleConfig(num_waypoints=6)))
    assert short.model.num_waypoints == 6  # the default model section takes the samples' T
    with pytest.raises(ValueError, match=r"model.num_waypoints=7 but data.samples.num_waypoints=6"):
        TrainConfig(data=short.data, model=replace(ModelConfig(), num_waypoints=7))


def test_evaluation_samples_and_loss_weights_are_one_constant() -> None:
    for where in (
        TrainConfig().eval_samples,
        _default(evaluate_policy, "num_samples"),
        _default(policy_forecaster, "num_samples"),
        _default(PlanningReport.__init__, "num_samples"),
    ):
        assert where == NUM_EVAL_SAMPLES
    assert ObjectiveSection().beta == _default(MTPLoss.__init__, "beta") == constants.PAPER_BETA
    assert ObjectiveSection().gamma == constants.PAPER_GAMMA
    assert _default(PriorPolicyGradientLoss.__init__, "gamma") == constants.PAPER_GAMMA
    assert _default(RelaxedPriorObjective.__init__, "gamma") == constants.PAPER_GAMMA
    assert ModelConfig().rho_max == _default(TrajectoryMixture.from_raw, "rho_max") == RHO_MAX


def test_the_reward_values_are_the_configs() -> None:
    c = PriorRewardConfig()
    assert _default(reachable_lanes_reward, "r_d") == c.r_d
    assert [_default(sdv_route_reward, n) for n in ("r_tp", "r_fp", "r_tn", "r_fn")] == [c.r_tp, c.r_fp, c.r_tn, c.r_fn]


def test_every_string_choice_is_checked_naming_its_key_and_values() -> None:
    import pytest

    from rl_prior.config import DataConfig, OptimSection

    cases = [
        (lambda: DataConfig(source="nuscenes"), r"data.source must be one of \('sumo', "),
        (
            lambda: SampleConfig(raster_dtype="int4"),
            r"data.samples.raster_dtype\) must be one of \('float16', 'int8'\)",
        ),
        (lambda: ObjectiveSection(prior="magic"), r"objective.prior must be one of \('none', 'reinforce'"),
        (lambda: ObjectiveSection(relaxed_field="nowhere"), r"objective.relaxed_field must be one of"),
        (lambda: ObjectiveSection(relaxed_on="both"), r"objective.relaxed_on must be one of \('mean', 'reparam'\)"),
        (lambda: OptimSection(schedule="linear"), r"optim.schedule must be one of \('cosine', 'constant'\)"),
        (lambda: TrainConfig(logger="wandb"), r"logger must be one of \('csv', 'tensorboard', 'none'\)"),
        (lambda: TrainConfig(device="tpu"), r"device must be one of \('cpu', 'cuda', 'auto'\)"),
        (lambda: ModelConfig(anchor="x"), r"model.anchor must be one of"),
    ]
    for make, message in cases:
        with pytest.raises(ValueError, match=message):
            make()
    assert TrainConfig(device="cuda:1").device == "cuda:1"


def test_the_default_producers_keep_the_names_the_cache_key_gave_them() -> None:
    """Splitting ``rl_prior.data.samples`` moved the default producers to ``rl_prior.data.producers``; the cache
    key names them as before, so that no cache is rebuilt (``rl_prior.data.cache.KEY_NAMES``)."""
    from rl_prior.data import ScenarioSource
    from rl_prior.data.cache import cache_spec

    spec = cache_spec(ScenarioSource(), SampleConfig(), "train")
    assert spec["prior_factory"] == "rl_prior.data.samples.map_prior_factory"
    assert spec["raster_fn"] == "rl_prior.data.samples.map_input_raster"
