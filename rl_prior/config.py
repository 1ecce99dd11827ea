"""The training configuration: typed dataclasses, one line of doc per field, registered with Hydra.

Hydra composes ``configs/train.yaml`` (and an ``experiment=...`` file per row of the paper's ablation) onto
this schema, so a misspelt key fails with Hydra's "Key 'x' not in 'TrainConfig'" before anything runs.
The library's own config objects (``ModelConfig``, ``EstimatorConfig``, ``PriorRewardConfig``, ...) are built
from these by ``rl_prior.training.build``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore


@dataclass
class DataConfig:
    source: str = "sumo"  # sumo (the simulator, the default) | av2_forecasting | av2_sensor
    root: str | None = None  # AV2 data root; default: $RL_PRIOR_DATA_ROOT or ../shared/data/av2
    num_scenarios: int = 160  # simulator: scenarios (SUMO: 80 per simulation, numbers seed .. seed + n - 1)
    scenario_seed: int = 0  # simulator: first scenario number
    sumo: dict = field(default_factory=dict)  # SUMO source overrides (rl_prior.data.sumo.SumoConfig fields)
    val_fraction: float = 0.5  # share of scenarios held out for evaluation (split by scenario, not actor)
    cache_root: str | None = None  # sample cache; default: $RL_PRIOR_CACHE or .cache/samples
    workers: int = 2  # processes building the cache
    batch_size: int = 64  # actors per optimisation step (global, across processes)
    history_steps: int = 11  # past states per actor including the present
    prediction_stride_s: float = 1.0  # seconds between prediction times taken from one scenario


@dataclass
class ModelSection:
    width: int = 64  # feature width
    raster_depth: int = 4  # stride-2 conv layers over the raster
    interaction_rounds: int = 2  # graph-propagation rounds over the actors of a scene
    num_modes: int = 16  # K
    num_waypoints: int = 11  # T (0..5 s every 0.5 s)
    sigma_min: float = 0.1  # metres
    reconstruction: bool = False  # auxiliary reachable-lanes reconstruction head (paper ablation)


@dataclass
class RewardSection:
    route: bool = True  # add the SDV-route term (Eq. 2) to the reachable-lanes term (Eq. 1)
    r_d: float = 1.0  # Eq. 1 magnitude (paper: 1)
    r_tp: float = 1.0  # Eq. 2 true positive, a reward (paper magnitude 1)
    r_fp: float = 1.0  # Eq. 2 false positive, applied as a penalty (paper magnitude 1)
    r_tn: float = 0.1  # Eq. 2 true negative, a reward (paper 0.1)
    r_fn: float = 1.0  # Eq. 2 false negative, applied as a penalty (paper magnitude 1)


@dataclass
class EstimatorSection:
    num_samples: int = 48  # S per actor (a multiple of K for Rao-Blackwell)
    estimator: str = "waypoint"  # trajectory | waypoint
    baseline: str = "leave_one_out"  # none | mean (biased) | leave_one_out | critic
    rao_blackwell_modes: bool = False  # stratify over modes, exact mode-weight gradient
    normalize_advantage: bool = False  # biased step-size heuristic


@dataclass
class ObjectiveSection:
    beta: float = 0.1  # weight of L_symmetric (paper 0.1)
    gamma: float = 0.1  # weight of the prior term (paper 0.1)
    prior: str = "reinforce"  # none | reinforce | relaxed | reconstruction
    relaxed_field: str = "reachable"  # relaxed prior: reachable (distance to the lanes) | centerline
    relaxed_on: str = "reparam"  # relaxed prior applied to: mean | reparam (reparameterised samples)
    reconstruction_weight: float = 1.0  # weight of the per-pixel cross-entropy of the reconstruction head
    reward: RewardSection = field(default_factory=RewardSection)
    estimator: EstimatorSection = field(default_factory=EstimatorSection)


@dataclass
class OptimSection:
    lr: float = 1e-3  # Adam (the paper's 5e-6 x batch scaling targets a far larger model and dataset)
    weight_decay: float = 0.0
    grad_clip: float = 10.0  # max global gradient norm
    steps: int = 300  # optimisation steps


@dataclass
class TrainConfig:
    experiment: str = "reinforce_reach_route"  # the ablation row, names the run directory
    seed: int = 0
    device: str = "cpu"  # cpu | cuda | auto (cuda when present)
    threads: int = 2  # torch CPU threads per process
    run_dir: str = "runs/${experiment}"  # checkpoints, logs, metrics
    resume: bool = True  # continue from run_dir/checkpoint.pt when it exists
    checkpoint_every: int = 100  # steps between atomic checkpoints (and at the end)
    log_every: int = 10  # steps between logged scalars
    logger: str = "csv"  # csv | tensorboard | none
    progress: bool = True  # progress bar
    evaluate: bool = True  # evaluate on the held-out scenarios at the end
    eval_samples: int = 50  # smooth samples per actor for the metrics
    eval_figures: int = 4  # forecast figures of held-out actors written to run_dir/figures
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelSection = field(default_factory=ModelSection)
    objective: ObjectiveSection = field(default_factory=ObjectiveSection)
    optim: OptimSection = field(default_factory=OptimSection)


def register_configs() -> None:
    """Register the schema as ``train_schema`` (``configs/train.yaml`` lists it first in its defaults)."""
    ConfigStore.instance().store(name="train_schema", node=TrainConfig)
