"""From a ``TrainConfig`` to the objects of a run: data, environment, policy, losses, optimiser."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import Tensor

from rl_prior import keys
from rl_prior.config import TrainConfig
from rl_prior.grid import RasterGrid
from rl_prior.models import RECONSTRUCTION_LOGITS, ModelConfig, make_policy, scene_ids
from rl_prior.objectives import EstimatorConfig, MTPLoss, PriorForecastObjective, PriorPolicyGradientLoss
from rl_prior.objectives.relaxed import ReconstructionLoss, RelaxedPriorObjective

PRIORS = ("none", "reinforce", "relaxed", "reconstruction")


@dataclass
class RunData:
    """The cached samples split by scenario into training and held-out sets."""

    samples: TensorDictBase  # all samples, memory-mapped
    train_index: Tensor  # [N_train] sample indices
    val_index: Tensor  # [N_val]
    scene_of: Tensor  # [N] scene id per sample
    cache_path: str
    grid: RasterGrid


def build_data(cfg: TrainConfig, progress: bool = True) -> RunData:
    """Build (or reuse) the sample cache of the configured source and split it by scenario."""
    from rl_prior.data import SampleConfig, SampleDataset, ScenarioSource, SumoConfig, build_cache

    d = cfg.data
    sumo = SumoConfig.from_overrides(d.sumo)
    source = ScenarioSource(d.source, d.root, num_scenarios=d.num_scenarios, seed=d.scenario_seed, sumo=sumo)
    sample_cfg = SampleConfig(
        history_steps=d.history_steps,
        num_waypoints=cfg.model.num_waypoints,
        prediction_stride_s=d.prediction_stride_s,
        distance_fields=cfg.objective.prior == "relaxed",  # the relaxations' fields, only where used
    )
    info = build_cache(source, sample_cfg, mode="train", cache_root=d.cache_root, workers=d.workers, progress=progress)
    samples = SampleDataset(info.path).samples
    scenario = samples.get(keys.SCENARIO_INDEX)
    scenarios = torch.unique(scenario)
    g = torch.Generator().manual_seed(cfg.seed)
    perm = scenarios[torch.randperm(len(scenarios), generator=g)]
    n_val = max(1, round(d.val_fraction * len(scenarios))) if len(scenarios) > 1 and d.val_fraction > 0 else 0
    val_scenarios = perm[:n_val]
    is_val = torch.isin(scenario, val_scenarios)
    return RunData(
        samples=samples,
        train_index=torch.nonzero(~is_val).squeeze(-1),
        val_index=torch.nonzero(is_val).squeeze(-1),
        scene_of=scene_ids(scenario, samples.get(keys.TIME_INDEX)),
        cache_path=str(info.path),
        grid=sample_cfg.grid,
    )


def model_config(cfg: TrainConfig, example: TensorDictBase) -> ModelConfig:
    m = cfg.model
    return ModelConfig(
        num_modes=m.num_modes,
        num_waypoints=m.num_waypoints,
        num_features=example.get(keys.HISTORY).shape[-1],
        history_steps=example.get(keys.HISTORY).shape[-2],
        raster_channels=example.get(keys.RASTER).shape[-3],
        width=m.width,
        raster_depth=m.raster_depth,
        interaction_rounds=m.interaction_rounds,
        reconstruction=m.reconstruction or cfg.objective.prior == "reconstruction",
        sigma_min=m.sigma_min,
    )


def estimator_config(cfg: TrainConfig) -> EstimatorConfig:
    e = cfg.objective.estimator
    return EstimatorConfig(e.num_samples, e.estimator, e.baseline, e.rao_blackwell_modes, e.normalize_advantage)


def build_reward(cfg: TrainConfig, grid: RasterGrid):
    """The environment's reward: Eq. 1 (+ Eq. 2 when ``objective.reward.route``), paper magnitudes by default."""
    from rl_prior.rewards import PriorReward, PriorRewardConfig

    r = cfg.objective.reward
    config = PriorRewardConfig(
        r_d=r.r_d,
        r_tp=r.r_tp,
        r_fp=-abs(r.r_fp),
        r_tn=r.r_tn,
        r_fn=-abs(r.r_fn),
        route_weight=1.0 if r.route else 0.0,
    )
    return PriorReward(grid=grid, config=config)


def build_objective(
    cfg: TrainConfig, example: TensorDictBase, grid: RasterGrid, sampler=None
) -> tuple[PriorForecastObjective, torch.nn.Module | None]:
    """The policy and its losses. Returns ``(objective, critic or None)``; losses use ``reduction="sum"`` and
    the trainer normalises them over the global batch."""
    from envs import PriorForecastEnv

    o = cfg.objective
    if o.prior not in PRIORS:
        raise ValueError(f"objective.prior must be one of {PRIORS}, got {o.prior!r}")
    mcfg = model_config(cfg, example)
    policy = make_policy(mcfg)
    mtp = MTPLoss(beta=o.beta, reduction="sum")
    prior, critic, extra = None, None, []
    if o.prior == "reinforce":
        env = PriorForecastEnv(example, T=mcfg.num_waypoints, grid=grid, reward=build_reward(cfg, grid))
        est = estimator_config(cfg)
        if est.baseline == "critic":
            critic = make_critic(mcfg)
        prior = PriorPolicyGradientLoss(env, est, gamma=o.gamma, critic=critic, sampler=sampler)
        prior.reduction = "sum"
    elif o.prior == "relaxed":
        from rl_prior.rewards import RelaxedPriorLoss

        field_key = {"reachable": keys.REACHABLE_DISTANCE, "centerline": keys.CENTERLINE_DISTANCE}.get(o.relaxed_field)
        if field_key is None:
            raise ValueError(f"objective.relaxed_field must be reachable or centerline, got {o.relaxed_field!r}")
        relaxed = RelaxedPriorObjective(
            RelaxedPriorLoss(field_key=field_key, grid=grid),
            on=o.relaxed_on,
            num_samples=o.estimator.num_samples,
            gamma=o.gamma,
        )
        relaxed.reduction = "sum"
        extra.append(relaxed)
    elif o.prior == "reconstruction":
        recon = ReconstructionLoss(RECONSTRUCTION_LOGITS, weight=o.reconstruction_weight)
        recon.reduction = "sum"
        extra.append(recon)
    return PriorForecastObjective(policy, mtp=mtp, prior=prior, extra=extra), critic


class HistoryCritic(torch.nn.Module):
    """V(x): the expected waypoint rewards ``[B, T]`` from the actor's history alone."""

    def __init__(self, mcfg: ModelConfig) -> None:
        super().__init__()
        from rl_prior.models.encoders import HistoryEncoder

        self.history = HistoryEncoder(mcfg.num_features, mcfg.width, mcfg.history_steps)
        self.out = torch.nn.Linear(mcfg.width, mcfg.num_waypoints)

    def forward(self, history: Tensor, valid: Tensor) -> Tensor:
        return self.out(self.history(history, valid))


def make_critic(mcfg: ModelConfig) -> torch.nn.Module:
    """The critic baseline as a TorchRL ``ValueOperator`` writing ``state_value [B, T]``."""
    from torchrl.modules import ValueOperator

    return ValueOperator(HistoryCritic(mcfg), in_keys=[keys.HISTORY, keys.HISTORY_VALID])
