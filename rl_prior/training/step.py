"""One optimisation step of the training run, in one direction, as a TorchRL user expects.

A global batch of whole scenes; this process's scenes -> ``env.reset`` (observation and state) -> the policy,
one forward (the mixture parameters) -> their one ``TrajectoryMixture`` (``step_mixture``) -> S samples per
actor -> ``env.step`` on their stride-0 ``[S, B]`` view (the waypoint rewards) -> the losses, which read the
action, ``("next", "waypoint_reward")`` and the step's mixture (``step_losses``). They are summed over actors and
divided by the global counts; backward, clip, Adam (``train_step``). The step's inputs are checked at
``env.reset``, its outputs (the summed loss and the gradient norm) in one host sync before the optimiser steps
(``check_step_finite``); the checks between are skipped (``rl_prior.finite``: ``RL_PRIOR_DEBUG_CHECKS=1`` runs
them). The run around it (data, resume, checkpoints, curves, evaluation) is ``rl_prior.training.loop``.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor

from envs import PriorForecastEnv, broadcast_to_samples
from rl_prior import keys
from rl_prior.config import OptimSection
from rl_prior.distributions import TrajectoryMixture
from rl_prior.finite import inner_checks_skipped
from rl_prior.objectives import PriorForecastObjective
from rl_prior.objectives.reduction import LOSS_PREFIX, denominator_key
from rl_prior.training.distributed import DistInfo, global_sum
from rl_prior.training.schedule import learning_rate

Sampler = Callable[[TrajectoryMixture], tuple[Tensor, Tensor]]
"""``dist [B] -> (samples [S, B, T, 2], modes [S, B])``: the S samples per actor of a step."""


class NonFiniteError(FloatingPointError):
    """A loss or gradient became NaN/inf; the message names the samples responsible."""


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
