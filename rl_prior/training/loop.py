"""The training run, top to bottom: data -> environment, policy and losses -> steps -> checkpoints -> evaluation.

Each optimisation step is ``rl_prior.training.step.train_step`` (reset, one forward, one mixture, S samples,
env step, losses, backward, clip, one finiteness check, Adam; its names are re-exported here). Every
``checkpoint_every`` steps (and at the end) the full state (model, critic, optimiser, RNG, batch position) is
written atomically; ``resume`` continues from it, and a resumed run ends bit-for-bit where an uninterrupted
one does. ``init_from=RUN`` starts a fresh run from RUN's weights (``rl_prior.training.init_from``).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch import Tensor
from tqdm import tqdm

from rl_prior.baselines import evaluate_baselines
from rl_prior.config import TrainConfig, to_container
from rl_prior.data.batching import BatchPosition, SceneBatchSampler, shard_by_scene
from rl_prior.distributions import TrajectoryMixture
from rl_prior.metrics.evaluation import evaluate_policy, forecast_metrics
from rl_prior.metrics.figure import data_credit
from rl_prior.training.build import build_critic, build_env, build_objective, build_policy
from rl_prior.training.checkpoint import CHECKPOINT, load_checkpoint, rng_state, save_checkpoint, set_rng_state
from rl_prior.training.data import RunData, build_data
from rl_prior.training.distributed import DistInfo, GlobalNoiseSampler, global_sum, init_distributed
from rl_prior.training.init_from import init_from_run
from rl_prior.training.resume import check_resume, data_identity, truncate_csv_logs, validate_config
from rl_prior.training.run_lock import lock_run_dir
from rl_prior.training.step import (
    NonFiniteError,
    Sampler,
    StepResult,
    check_step_finite,
    non_finite_rows,
    non_finite_terms,
    normalised_terms,
    sample_ids,
    step_losses,
    step_mixture,
    train_step,
)
from rl_prior.training.threads import AUTO, resolve_threads

__all__ = [  # the step's names, re-exported: the loop is where callers have imported them from
    "NonFiniteError",
    "Sampler",
    "StepResult",
    "TrainResult",
    "check_step_finite",
    "curve_index",
    "curve_metrics",
    "non_finite_rows",
    "non_finite_terms",
    "normalised_terms",
    "resolve_device",
    "sample_ids",
    "step_losses",
    "step_mixture",
    "train",
    "train_step",
]

log = logging.getLogger(__name__)


@dataclass
class TrainResult:
    run_dir: str
    steps: int
    history: list[dict] = field(default_factory=list)  # logged scalars, one dict per logged step
    metrics: dict | None = None  # evaluation on the held-out scenarios
    baselines: dict | None = None  # rl_prior.baselines' rows on the same scenarios


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device=cuda but no CUDA device is available (use device=cpu or device=auto)")
    return torch.device(name)


CURVE_METRICS = {
    "eval_fle": "fle/all",
    "eval_mean_ade": "mean_ade/all",
    "eval_min_ade": "min_ade/all",
    "eval_point_ade": "point_ade/all",
}
"""Logged held-out curves (``eval_every``): name -> metric of ``ForecastMetrics`` over all moving actors
(FLE in %, distances in m)."""


def curve_index(val_index: Tensor, scene_of: Tensor, num_actors: int) -> Tensor:
    """The held-out samples of the first whole scenes (by scene id) holding at least ``num_actors``, or all."""
    scenes = scene_of[val_index]
    ids, counts = torch.unique(scenes, return_counts=True)
    keep = ids[: int(torch.searchsorted(counts.cumsum(0), num_actors)) + 1]
    return val_index[torch.isin(scenes, keep)]


def curve_metrics(
    policy: torch.nn.Module,
    data: RunData,
    index: Tensor,
    cfg: TrainConfig,
    device: torch.device,
    info: DistInfo | None = None,
) -> dict[str, float]:
    """The ``CURVE_METRICS`` of ``policy`` on held-out ``index`` (fixed seed; the training RNG untouched).

    Collective: every process evaluates its share of the scene batches (``forecast_metrics``' ``part``) and
    the sums are added over processes, so the curve costs each of them 1/world_size of it (rank 0 alone
    kept the others waiting) and the values do not depend on the process count but for float summation order.
    ``info``: this process's place in the run (default: the only process).
    """
    info = info or DistInfo()
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        m = forecast_metrics(
            policy,
            data.samples,
            index,
            data.scene_of,
            data.grid,
            cfg.eval_curve_samples,
            cfg.data.batch_size,
            device,
            seed=cfg.seed,
            part=(info.rank, info.world_size),
        )
    m.totals = global_sum(m.totals.to(device), info).cpu()  # float64 sums and counts: the parts add exactly
    result = m.compute()
    scale = {"eval_fle": 100.0}
    return {name: result[key] * scale.get(name, 1.0) for name, key in CURVE_METRICS.items() if key in result}


def _logger(cfg: TrainConfig, run_dir: Path):  # noqa: ANN202 (a TorchRL logger or None)
    if cfg.logger == "none":
        return None
    from torchrl.record.loggers import CSVLogger, TensorboardLogger

    cls = {"csv": CSVLogger, "tensorboard": TensorboardLogger}.get(cfg.logger)
    if cls is None:
        raise ValueError(f"logger must be csv, tensorboard or none, got {cfg.logger!r}")
    if cfg.logger == "tensorboard":
        try:
            import tensorboard  # noqa: F401
        except ImportError as err:
            raise ImportError("logger=tensorboard needs TensorBoard: pip install 'rl_prior[tensorboard]'") from err
    return cls(exp_name="logs", log_dir=str(run_dir))


def train(cfg: TrainConfig) -> TrainResult:
    """Run (or resume) the training described by ``cfg``; see the module docstring."""
    validate_config(cfg)
    device = resolve_device(cfg.device)
    threads = resolve_threads(cfg.threads)
    torch.set_num_threads(threads)
    info = init_distributed(device)
    if info.world_size > 1 and device.type == "cuda":
        device = torch.device("cuda", info.local_rank)
    torch.manual_seed(cfg.seed)
    run_dir = Path(cfg.run_dir)
    show = cfg.progress and info.is_main
    run_lock = lock_run_dir(run_dir) if info.is_main else None  # one writer per run dir

    data = build_data(cfg, progress=show)
    if len(data.train_index) == 0:
        raise ValueError(f"no training samples in {data.cache_path}")
    example = data.samples[data.train_index[:2]].to(device)
    env = build_env(cfg, example, data.grid)
    policy = build_policy(cfg, example).to(device)
    critic = build_critic(cfg, example)
    critic = critic.to(device) if critic is not None else None
    model = torch.nn.ModuleDict({"policy": policy, **({"critic": critic} if critic is not None else {})})
    params = list(model.parameters())
    forward, fit = policy, critic
    if info.world_size > 1:  # DDP averages the gradients of policy and critic across processes in backward
        forward = torch.nn.parallel.DistributedDataParallel(policy)
        fit = torch.nn.parallel.DistributedDataParallel(critic) if critic is not None else None
    objective = build_objective(cfg, example, data.grid, critic=fit).to(device)  # the losses get the wrappers
    optimizer = torch.optim.Adam(params, lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay)
    noise = GlobalNoiseSampler(cfg.seed)
    estimator = cfg.objective.estimator

    step, position = 0, BatchPosition(0, 0)
    state = load_checkpoint(run_dir / CHECKPOINT) if cfg.resume else None
    if state is not None:
        check_resume(state, to_container(cfg), data.cache_path, run_dir / CHECKPOINT, data)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        set_rng_state(state["rng"])
        step, position = state["step"], BatchPosition(**state["position"])
        if cfg.threads == AUTO and state.get("threads", threads) != threads:  # its float sums: bit-for-bit
            threads = state["threads"]
            log.info("threads=auto: %d thread(s), as the run being resumed", threads)
            torch.set_num_threads(threads)
        log.info("resumed %s at step %d", run_dir, step)
    started_from = state.get("init_from") if state is not None else None
    if state is None and cfg.init_from:  # only a fresh start: a resumed run continues its own weights
        started_from = init_from_run(model, cfg.init_from, asdict(policy.module.config))
    history: list[dict] = state["history"] if state is not None else []
    if info.is_main:
        truncate_csv_logs(run_dir, step)  # rows past the checkpoint are logged again

    logger = _logger(cfg, run_dir) if info.is_main else None
    sampler = SceneBatchSampler(data.scene_of[data.train_index], cfg.data.batch_size, cfg.seed)
    batches = sampler.iterate(position)
    curve_at = curve_index(data.val_index, data.scene_of, cfg.eval_curve_actors) if len(data.val_index) else None
    bar = tqdm(total=cfg.optim.steps, initial=step, desc=cfg.experiment, disable=not show, unit="step")
    identity = data_identity(data)  # the scenarios trained on and held out, for resume and evaluate
    t0 = time.perf_counter()
    while step < cfg.optim.steps:
        position, local = next(batches)
        global_index = data.train_index[local]
        mine = shard_by_scene(global_index, data.scene_of, info.rank, info.world_size)
        batch = data.samples[global_index[mine]].to(device)
        noise.set_batch(step, len(global_index))

        def draw(dist: TrajectoryMixture, mine: Tensor = mine) -> tuple[Tensor, Tensor]:
            return noise.draw(dist, mine, estimator.num_samples, estimator.rao_blackwell_modes)

        last = step + 1 == cfg.optim.steps
        curve = curve_at is not None and cfg.eval_every > 0 and (step + 1) % cfg.eval_every == 0
        logged = (step + 1) % cfg.log_every == 0 or last or curve
        out = train_step(
            batch, env, forward, objective, draw, optimizer, params, cfg.optim, step, info, diagnose=logged
        )
        losses, terms, loss, grad_norm, lr = out.losses, out.terms, out.loss, out.grad_norm, out.lr
        step += 1
        position = BatchPosition(position.epoch, position.index + 1)

        if logged:
            row = {"step": step, "loss": float(global_sum(loss.detach(), info)), "grad_norm": float(grad_norm)}
            row.update({k: float(v.detach()) for k, v in losses.items() if v.numel() == 1})  # this process's
            row.update({k: float(global_sum(v.detach(), info)) for k, v in terms.items()})  # global means
            row["actors_per_s"] = cfg.data.batch_size * cfg.log_every / max(time.perf_counter() - t0, 1e-9)
            row["lr"] = lr
            if curve:  # every process: its share of the held-out batches
                row.update(curve_metrics(policy, data, curve_at, cfg, device, info))
            t0 = time.perf_counter()
            history.append(row)
            if logger is not None:
                for k, v in row.items():
                    if k != "step":
                        logger.log_scalar(k, v, step=step)
            bar.set_postfix({k: f"{row[k]:.3g}" for k in ("loss", "reward_mean") if k in row})
        bar.update()
        if info.is_main and (step % cfg.checkpoint_every == 0 or step == cfg.optim.steps):
            save_checkpoint(
                run_dir / CHECKPOINT,
                {
                    "step": step,
                    "position": asdict(position),
                    "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "rng": rng_state(),
                    "history": history,
                    "config": to_container(cfg),
                    "model_config": asdict(policy.module.config),
                    "cache_path": data.cache_path,
                    "data": identity,
                    "threads": threads,
                    "processes": info.world_size,
                    "init_from": started_from,
                },
            )
    bar.close()
    result = TrainResult(str(run_dir), step, history)
    if cfg.evaluate and info.is_main and len(data.val_index):
        result.metrics = evaluate_policy(
            policy,
            data.samples,
            data.val_index,
            data.scene_of,
            data.grid,
            cfg.eval_samples,
            cfg.data.batch_size,
            device,
            seed=cfg.seed,
            figures=cfg.eval_figures,
            figure_dir=run_dir / "figures",
            credit=data_credit(cfg.data.source),
        )
        (run_dir / "metrics.json").write_text(json.dumps(result.metrics, indent=1, default=_json_default))
        result.baselines = evaluate_baselines(data.samples, data.val_index, data.grid)
    if run_lock is not None:
        run_lock.release()
    return result


def _json_default(x: object) -> object:
    return x.tolist() if isinstance(x, torch.Tensor) else str(x)
