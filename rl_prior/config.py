"""The training configuration: typed dataclasses, one line of doc per field, registered with Hydra.

Hydra composes ``configs/train.yaml`` (and an ``experiment=...`` file per row of the paper's ablation) onto
this schema, so a misspelt key fails with Hydra's "Key 'x' not in 'TrainConfig'" before anything runs.
One config per concept: the sections of the library's own objects *are* the library's frozen dataclasses
(``data.samples``: ``SampleConfig``, which owns the grid, H, T and both dts, the model's T and dt derive from
it; ``model``: ``ModelConfig``; ``objective.reward``: ``PriorRewardConfig``, signed; ``objective.estimator``:
``EstimatorConfig``), each with its defaults and validation in one place. A checkpoint's stored config from
before a key moved loads through ``upgrade``.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal, get_args

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from rl_prior.constants import PAPER_BETA, PAPER_GAMMA
from rl_prior.data.samples import SampleConfig
from rl_prior.data.sources import SOURCES, ScenarioSource
from rl_prior.data.sumo.config import NAMED_CONFIGS, SumoConfig
from rl_prior.metrics.forecasting import NUM_EVAL_SAMPLES
from rl_prior.models.predictor import ModelConfig
from rl_prior.objectives.estimators import EstimatorConfig
from rl_prior.objectives.relaxed import RELAXED_FIELDS, RELAXED_ON
from rl_prior.rewards import PriorRewardConfig

# The string choices of the sections, each one ``Literal`` (its values: ``get_args``); the fields are typed ``str``
# (what OmegaConf and the checkpoints hold) and checked in ``__post_init__``, naming the key and the values.
Prior = Literal["none", "reinforce", "relaxed", "reconstruction"]
Schedule = Literal["cosine", "constant"]
Logger = Literal["csv", "tensorboard", "none"]
Device = Literal["cpu", "cuda", "auto"]
PRIORS: tuple[str, ...] = get_args(Prior)
SCHEDULES: tuple[str, ...] = get_args(Schedule)
LOGGERS: tuple[str, ...] = get_args(Logger)
DEVICES: tuple[str, ...] = get_args(Device)


def check_choice(key: str, value: str, allowed: tuple[str, ...]) -> None:
    """Raise ``ValueError`` naming ``key``, its allowed values and ``value`` unless it is one of them."""
    if value not in allowed:
        raise ValueError(f"{key} must be one of {allowed}, got {value!r}")


@dataclass
class DataConfig:
    source: str = "sumo"  # sumo (the simulator, the default) | av2_forecasting | av2_sensor | womd
    # data root; default: AV2 $RL_PRIOR_DATA_ROOT or ../shared/data/av2, WOMD $RL_PRIOR_WOMD_ROOT or ../shared/data/womd
    root: str | None = None
    # simulator: scenarios, numbers seed .. seed + n - 1 (SUMO default: simulation 0 on grid3x2 holds 120, 1 on
    # grid2x2 80)
    num_scenarios: int = ScenarioSource.num_scenarios
    scenario_seed: int = 0  # simulator: first scenario number
    sumo: SumoConfig = field(default_factory=SumoConfig)  # the SUMO source: network, demand, violators
    val_fraction: float = 0.5  # share of scenarios held out for evaluation (split by scenario, not actor)
    split_seed: int = 0  # draws the held-out scenarios: every training seed is judged on the same split
    splits: list[str] | None = None  # full AV2 / WOMD download: [train split, evaluation split], e.g. [train,val]
    cache_root: str | None = None  # sample cache; default: $RL_PRIOR_CACHE or .cache/samples
    workers: int = 2  # processes building the cache
    batch_size: int = 64  # actors per optimisation step (global, across processes)
    # what a sample holds (part of the cache key): history H and its dt, waypoints T and their dt (the model's T
    # and dt are these), the grid, prediction_stride_s, raster_dtype (float16 | int8), ...
    samples: SampleConfig = field(default_factory=SampleConfig)

    def __post_init__(self) -> None:
        check_choice("data.source", self.source, SOURCES)


@dataclass
class ObjectiveSection:
    beta: float = PAPER_BETA  # weight of L_symmetric (the paper's 0.1)
    gamma: float = PAPER_GAMMA  # weight of the prior term (the paper's 0.1; the default row sets 1)
    prior_logit_weight: float = 1.0  # REINFORCE: share of its gradient through the mode logits (paper: 1)
    prior_scale_tril_weight: float = 1.0  # REINFORCE: share of its gradient through the covariances (paper: 1)
    prior: str = "reinforce"  # none | reinforce | relaxed | reconstruction (the last adds the model's head)
    relaxed_field: str = "reachable"  # relaxed prior: reachable (distance to the lanes) | centerline
    relaxed_on: str = "reparam"  # relaxed prior applied to: mean | reparam (estimator.num_samples rsamples)
    reconstruction_weight: float = 1.0  # weight of the per-pixel cross-entropy of the reconstruction head
    reward: PriorRewardConfig = field(default_factory=PriorRewardConfig)  # Eq. 1 + Eq. 2, signed
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)  # REINFORCE options

    def __post_init__(self) -> None:
        check_choice("objective.prior", self.prior, PRIORS)
        check_choice("objective.relaxed_field", self.relaxed_field, tuple(RELAXED_FIELDS))
        check_choice("objective.relaxed_on", self.relaxed_on, RELAXED_ON)


@dataclass
class OptimSection:
    lr: float = 1e-3  # Adam (the paper's 5e-6 x batch scaling targets a far larger model and dataset)
    weight_decay: float = 0.0
    grad_clip: float = 10.0  # max global gradient norm
    steps: int = 2500  # optimisation steps (the main job; the ablation trains 4000; see BENCHMARKS.md, "The main job")
    schedule: str = "cosine"  # learning rate: cosine (warm-up, then cosine decay to min_lr_ratio x lr) | constant
    warmup_steps: int = 20  # linear warm-up from lr / warmup_steps (cosine schedule)
    min_lr_ratio: float = 0.05  # final learning rate over lr (cosine schedule)

    def __post_init__(self) -> None:
        check_choice("optim.schedule", self.schedule, SCHEDULES)


DERIVED_MODEL_KEYS = ("num_waypoints", "waypoint_dt")
"""Fields of the ``model`` section that ``TrainConfig`` takes from ``data.samples``."""


@dataclass
class TrainConfig:
    experiment: str = "reinforce_reach_route"  # the ablation row, names the run directory
    seed: int = 0
    device: str = "cpu"  # cpu | cuda | auto (cuda when present)
    threads: int = 0  # torch CPU threads per process; 0: auto, the idle usable cores (rl_prior.training.threads)
    # processes training one run on this machine (data parallel); 0: auto, one single-thread process per usable
    # core when threads and device are auto / cpu, else 1 (rl_prior.training.launch)
    processes: int = 0
    run_dir: str = "runs/${experiment}/seed${seed}"  # checkpoints, logs, metrics (parallel seeds apart)
    resume: bool = True  # continue from run_dir/checkpoint.pt when it exists
    # start a fresh run from this run directory's weights (fine-tuning; same model config; optimiser fresh)
    init_from: str | None = None
    checkpoint_every: int = 100  # steps between atomic checkpoints (and at the end)
    log_every: int = 10  # steps between logged scalars (and the estimator-variance diagnostic)
    logger: str = "csv"  # csv | tensorboard | none
    progress: bool = True  # progress bar
    evaluate: bool = True  # evaluate on the held-out scenarios at the end
    eval_samples: int = NUM_EVAL_SAMPLES  # smooth samples per actor for the metrics
    eval_figures: int = 4  # forecast figures of held-out actors written to run_dir/figures
    eval_every: int = 100  # steps between held-out evaluations logged as eval_* curves (0: none)
    eval_curve_actors: int = 1024  # held-out actors (whole scenes, fixed) of each logged evaluation
    eval_curve_samples: int = 20  # smooth samples per actor of each logged evaluation
    data: DataConfig = field(default_factory=DataConfig)
    # sizes; the input shapes come from the samples, T and waypoint_dt from data.samples
    model: ModelConfig = field(default_factory=ModelConfig)
    objective: ObjectiveSection = field(default_factory=ObjectiveSection)
    optim: OptimSection = field(default_factory=OptimSection)

    def __post_init__(self) -> None:
        check_choice("logger", self.logger, LOGGERS)
        if not (self.device in DEVICES or self.device.startswith("cuda:")):
            raise ValueError(f"device must be one of {DEVICES} (or cuda:N), got {self.device!r}")
        # The model's T and dt are the samples' (one place: data.samples); a model section that names other
        # values than the samples' (and than the defaults, which it then takes over) is refused.
        s, m = self.data.samples, self.model
        for name in DERIVED_MODEL_KEYS:
            own, theirs = getattr(m, name), getattr(s, name)
            if own != theirs and own != getattr(ModelConfig, name):
                raise ValueError(
                    f"model.{name}={own} but data.samples.{name}={theirs}: the model's {name} is the samples'; "
                    f"set data.samples.{name}"
                )
        self.model = replace(m, **{name: getattr(s, name) for name in DERIVED_MODEL_KEYS})


def _writable(node: DictConfig) -> DictConfig:
    """Clear the read-only flag OmegaConf puts on frozen dataclass sections, so that Hydra can compose
    overrides onto them (the typed checks stay; ``to_object`` builds the frozen dataclasses again)."""
    OmegaConf.set_readonly(node, None)
    for key in node:
        child = node._get_node(key)
        if isinstance(child, DictConfig):
            _writable(child)
    return node


def schema() -> DictConfig:
    """``TrainConfig`` as a structured OmegaConf config that overrides can be merged onto."""
    return _writable(OmegaConf.structured(TrainConfig))


def to_container(cfg: TrainConfig) -> dict:
    """``cfg`` as plain data (what a checkpoint stores, and compares on resume)."""
    return OmegaConf.to_container(_writable(OmegaConf.structured(cfg)))


MOVED_KEYS: dict[str, str] = {
    "objective.estimator.estimator": "objective.estimator.kind",
    "data.history_steps": "data.samples.history_steps",
    "data.prediction_stride_s": "data.samples.prediction_stride_s",
    "data.raster_dtype": "data.samples.raster_dtype",
}
"""Dotted keys renamed or moved since a stored config was written -> where they are now (``upgrade``)."""


def upgrade(saved: Mapping[str, Any]) -> dict[str, Any]:
    """A stored config (a checkpoint's ``config``, plain data) in today's layout: every key of ``MOVED_KEYS``
    it holds moves to its new place, value kept, so that an older run still loads, resumes and evaluates. A
    config from before ``data.samples`` gets the sample config its run used: the defaults, with its moved keys
    and the model's T (which the data section then took from there)."""
    out = copy.deepcopy(dict(saved))
    before_samples = isinstance(out.get("data"), dict) and "samples" not in out["data"]
    for old, new in MOVED_KEYS.items():
        *old_path, old_leaf = old.split(".")
        node = out
        for part in old_path:
            node = node.get(part) if isinstance(node, dict) else None
        if not isinstance(node, dict) or old_leaf not in node:
            continue
        value = node.pop(old_leaf)
        *new_path, new_leaf = new.split(".")
        node = out
        for part in new_path:
            node = node.setdefault(part, {})
        node.setdefault(new_leaf, value)
    if before_samples:
        used = asdict(SampleConfig())
        if "num_waypoints" in out.get("model", {}):
            used["num_waypoints"] = out["model"]["num_waypoints"]
        out["data"]["samples"] = {**used, **out["data"].get("samples", {})}
    return out


def register_configs() -> None:
    """Register the schema as ``train_schema`` (``configs/train.yaml`` lists it first in its defaults) and the
    named SUMO sources as the group ``data/sumo`` (``data/sumo=uncalibrated``; none selected by default, which
    is ``SumoConfig()``: the ``calibrated_drivers`` source)."""
    store = ConfigStore.instance()
    store.store(name="train_schema", node=schema())
    for name, sumo in NAMED_CONFIGS.items():
        store.store(group="data/sumo", name=name, node=_writable(OmegaConf.structured(sumo)))
