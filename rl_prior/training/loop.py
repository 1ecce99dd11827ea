"""The training run, top to bottom: data -> environment, policy and losses -> steps -> checkpoints -> evaluation.

One optimisation step (``step_losses``), in one direction, as a TorchRL user expects: a global batch of whole
scenes; this process's scenes -> ``env.reset`` (observation and state) -> the policy, one forward (the
mixture parameters) -> S samples per actor -> ``env.step`` on their stride-0 ``[S, B]`` view (the waypoint
rewards) -> the losses, which read the action, ``("next", "waypoint_reward")`` and the mixture parameters.
They are summed over actors and divided by the global counts; backward, clip, Adam (``train_step``). The
step's inputs are checked at ``env.reset``, its outputs (the loss and the gradient norm) in one host sync
before the optimiser steps; the checks between are skipped (``rl_prior.finite``: ``RL_PRIOR_DEBUG_CHECKS=1``
runs them). The policy's output becomes one ``TrajectoryMixture`` per step (``step_mixture``), sampled from
and handed to every loss. Every
``checkpoint_every`` steps (and at the end) the full state (model, critic, optimiser, RNG, batch position) is
written atomically; ``resume`` continues from it, and a resumed run ends bit-for-bit where an uninterrupted
one does. ``init_from=RUN`` starts a fresh run from RUN's weights (``rl_prior.training.init_from``).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from tqdm import tqdm

from envs import PriorForecastEnv, broadcast_to_samples
from rl_prior import keys
from rl_prior.baselines import evaluate_baselines
from rl_prior.config import OptimSection, TrainConfig, to_container
from rl_prior.data.batching import BatchPosition, SceneBatchSampler, shard_by_scene
from rl_prior.distributions import TrajectoryMixture
from rl_prior.finite import inner_checks_skipped
from rl_prior.metrics.evaluation import evaluate_policy
from rl_prior.metrics.figure import data_credit
from rl_prior.objectives import PriorForecastObjective
from rl_prior.objectives.reduction import LOSS_PREFIX, denominator_key
from rl_prior.training.build import build_critic, build_env, build_objective, build_policy
from rl_prior.training.checkpoint import CHECKPOINT, load_checkpoint, rng_state, save_checkpoint, set_rng_state
from rl_prior.training.data import RunData, build_data
from rl_prior.training.distributed import DistInfo, GlobalNoiseSampler, global_sum, init_distributed
from rl_prior.training.init_from import init_from_run
from rl_prior.training.resume import check_resume, data_identity, truncate_csv_logs, validate_config
from rl_prior.training.run_lock import lock_run_dir
from rl_prior.training.schedule import learning_rate
from rl_prior.training.threads import AUTO, resolve_threads

log = logging.getLogger(__name__)

Sampler = Callable[[TrajectoryMixture], tuple[Tensor, Tensor]]
"""``dist [B] -> (samples [S, B, T, 2], modes [S, B])``: the S samples per actor of a step."""


class NonFiniteError(FloatingPointError):
    """A loss or gradient became NaN/inf; the message names the samples responsible."""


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


def sample_ids(batch: TensorDictBase, rows: torch.Tensor) -> list[dict]:
    """Provenance of the samples ``rows`` of a batch, for error messages."""
    out = []
    for r in rows.tolist()[:10]:
        out.append(
            {
                name: int(batch.get(k)[r])
                for name, k in (
                    ("scenario_index", keys.SCENARIO_INDEX),
                    ("track_index", keys.TRACK_INDEX),
                    ("time_index", keys.TIME_INDEX),
                )
            }
        )
    return out


def non_finite_rows(td: TensorDictBase) -> torch.Tensor:
    """Rows of a ``[B]`` tensordict with any non-finite floating entry."""
    bad = torch.zeros(td.batch_size[0], dtype=torch.bool, device=td.device)
    for value in td.values(include_nested=True, leaves_only=True):
        if value.is_floating_point():
            bad |= ~torch.isfinite(value.reshape(value.shape[0], -1)).all(-1)
    return torch.nonzero(bad).squeeze(-1)


def non_finite_terms(losses: TensorDictBase) -> dict[str, float]:
    """The ``loss_*`` terms of ``losses`` that are NaN or inf, by name (the error path: a host sync per term)."""
    return {
        name: float(value.detach().sum())
        for name, value in losses.items()
        if name.startswith(LOSS_PREFIX) and not torch.isfinite(value).all()
    }


def check_step_finite(
    loss: Tensor, grad_norm: Tensor, losses: TensorDictBase, batch: TensorDictBase, actors: TensorDictBase, step: int
) -> None:
    """Raise ``NonFiniteError`` naming the samples at fault when the step's loss (the sum of its ``loss_*``
    terms: a NaN or inf in any of them makes it non-finite) or its gradient norm is NaN or inf.

    One host sync per step, the only check on the training hot path that can fail there; naming the term and
    the samples costs more, and only when it fails.
    """
    if bool(torch.isfinite(torch.stack([loss.detach(), grad_norm.detach().to(loss.dtype)])).all()):
        return
    bad = non_finite_terms(losses)
    if bad:
        name, value = next(iter(bad.items()))
        rows = non_finite_rows(actors.select(keys.CONTEXT, keys.GROUND_TRUTH, keys.POLICY, strict=False))
        where = sample_ids(batch, rows) if len(rows) else "no non-finite input or output per sample"
        raise NonFiniteError(f"step {step}: {name} is {value}; offending samples: {where}")
    rows = non_finite_rows(batch.select(keys.CONTEXT, keys.GROUND_TRUTH, strict=False))
    ids = sample_ids(batch, rows)
    raise NonFiniteError(f"step {step}: gradient norm {float(grad_norm)}; non-finite samples {ids}")


def normalised_terms(losses: TensorDictBase, info: DistInfo) -> dict[str, torch.Tensor]:
    """Each ``loss_*`` term as its global-batch mean: summed over processes and divided by the global sum of
    the denominator the loss returned with it (``rl_prior.objectives.reduction.denominator_key``)."""
    terms = {}
    for name, value in losses.items():
        if not name.startswith(LOSS_PREFIX):
            continue
        key = denominator_key(name)
        if key not in losses.keys():
            raise KeyError(f"{name} has no {key}: a loss returns each term's denominator (1 for a mean)")
        terms[name] = value / global_sum(losses.get(key).to(value.device), info).clamp_min(1.0)
    return terms


def step_losses(
    batch: TensorDictBase,
    env: PriorForecastEnv,
    policy: torch.nn.Module,
    objective: PriorForecastObjective,
    draw: Sampler,
    *,
    diagnose: bool = False,
) -> tuple[TensorDict, TensorDictBase, TensorDictBase | None]:
    """The losses of one step on ``batch [B]``: ``(losses, actors [B], stepped [S, B] or None)``.

    ``draw(dist)`` gives the S samples per actor and their modes, every loss's (REINFORCE's, drawn without
    gradient, and the relaxation's, reparameterised); ``actors`` is the reset tensordict with the policy's
    output; ``stepped`` the samples, stepped in the environment when a loss reads their rewards (None when no
    loss needs samples, e.g. MTP only). ``diagnose`` asks the losses for their costlier diagnostics (a logged step).
    """
    actors = policy(env.reset(batch))  # observation + state in; one forward writes the mixture parameters
    dist = step_mixture(actors)  # the step's one mixture: sampled from, and handed to every loss
    stepped = None
    if objective.needs_samples:
        with nullcontext() if objective.reparameterised else torch.no_grad():  # REINFORCE's samples: constants
            action, modes = draw(dist)  # [S, B, T, 2] and the mode each sample was drawn from
        stepped = broadcast_to_samples(actors, action).set(keys.SAMPLE_MODE, modes)  # stride-0 [S, B] view
        if objective.needs_rewards:
            stepped = env.step(stepped)  # ("next", "waypoint_reward") [S, B, T]
    return objective(actors, stepped, dist=dist, diagnose=diagnose), actors, stepped


def step_mixture(actors: TensorDictBase) -> TrajectoryMixture:
    """The ``TrajectoryMixture [B]`` of the policy's output in ``actors`` (``keys.MIXTURE_PARAMS``); its
    parameters are checked unless inside ``rl_prior.finite.inner_checks_skipped`` (the training step, whose
    losses are checked instead)."""
    return TrajectoryMixture(*(actors.get(k) for k in keys.MIXTURE_PARAMS))


@dataclass
class StepResult:
    """What ``train_step`` returns: the losses' output, the normalised terms, their sum, the gradient norm
    (before clipping) and the learning rate; all tensors stay on the device (read them on logged steps only)."""

    losses: TensorDict
    terms: dict[str, Tensor]
    loss: Tensor
    grad_norm: Tensor
    lr: float


def train_step(
    batch: TensorDictBase,
    env: PriorForecastEnv,
    policy: torch.nn.Module,
    objective: PriorForecastObjective,
    draw: Sampler,
    optimizer: torch.optim.Optimizer,
    params: list[Tensor],
    optim: OptimSection,
    step: int,
    info: DistInfo,
    *,
    diagnose: bool = False,
) -> StepResult:
    """One optimisation step of ``train()`` on this process's ``batch``: ``step_losses``, the global-batch
    means, backward, clip, one finiteness check (``check_step_finite``: the step's one host sync), Adam.

    The inputs are checked at ``env.reset``; the checks of what the step computes from them are skipped
    (``rl_prior.finite.inner_checks_skipped``; ``RL_PRIOR_DEBUG_CHECKS=1`` runs them) because a NaN or inf
    they would catch reaches the loss or the gradient, which ``check_step_finite`` checks before the
    optimiser touches the weights.
    """
    with inner_checks_skipped():
        try:
            losses, actors, _ = step_losses(batch, env, policy, objective, draw, diagnose=diagnose)
        except ValueError as err:  # e.g. a non-finite input at reset: name the samples at fault
            rows = non_finite_rows(batch.select(keys.CONTEXT, keys.GROUND_TRUTH, strict=False))
            if not len(rows):
                raise
            raise NonFiniteError(f"step {step}: {err}; non-finite inputs in samples {sample_ids(batch, rows)}") from err
        terms = normalised_terms(losses, info)
        loss = torch.stack(list(terms.values())).sum()
        optimizer.zero_grad(set_to_none=True)
        (loss * info.world_size).backward()  # DDP averages gradients over processes: undo its 1/world
        grad_norm = torch.nn.utils.clip_grad_norm_(params, optim.grad_clip)
    check_step_finite(loss, grad_norm, losses, batch, actors, step)
    lr = learning_rate(step, optim.lr, optim.steps, optim.schedule, optim.warmup_steps, optim.min_lr_ratio)
    for group in optimizer.param_groups:
        group["lr"] = lr
    optimizer.step()
    return StepResult(losses, terms, loss, grad_norm, lr)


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
    policy: torch.nn.Module, data: RunData, index: Tensor, cfg: TrainConfig, device: torch.device
) -> dict[str, float]:
    """The ``CURVE_METRICS`` of ``policy`` on held-out ``index`` (fixed seed; the training RNG untouched)."""
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        m = evaluate_policy(
            policy,
            data.samples,
            index,
            data.scene_of,
            data.grid,
            cfg.eval_curve_samples,
            cfg.data.batch_size,
            device,
            seed=cfg.seed,
        )
    scale = {"eval_fle": 100.0}
    return {name: m[key] * scale.get(name, 1.0) for name, key in CURVE_METRICS.items() if key in m}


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
            if curve and info.is_main:
                row.update(curve_metrics(policy, data, curve_at, cfg, device))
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
