"""Where the main job's training step spends its time: per phase, against the machine's compute floor.

The main job's config (``configs/train.yaml`` defaults: B=64, S = ``objective.estimator.num_samples``, MTP +
REINFORCE prior, the real predictor), its real cached samples (``$RL_PRIOR_CACHE``), built with the same
``rl_prior.training.build`` / ``rl_prior.training.data`` functions as ``train()``, and the step of ``train()``
cut into phases: each phase's wall and process-CPU time (all threads; steadier on a shared machine), median over
the steps, at 1 and 2 threads. The periodic work of ``train()`` is amortised per step as it runs it: the
logged scalars every ``log_every`` steps (with the estimator-variance diagnostic of the prior loss), the
held-out curves every ``eval_every`` steps, the checkpoint every ``checkpoint_every``.

FLOPs of one step (forward, losses, backward) by ``torch.utils.flop_counter.FlopCounterMode`` (it counts the
matmuls and convolutions only; the elementwise work, most of the estimator's, is not in it), and the achieved
flop/s against a large float32 matmul timed in the same run.

``--ab``: the step as ``train()`` runs it now against the step as it ran at 757af73 (its first raster layer,
the inner checks it ran, here by ``RL_PRIOR_DEBUG_CHECKS=1``, its host sync per loss term and on the gradient
norm), one change at a time, interleaved in one process, same batches: medians and ratios, and each variant's
gradient and updated weights compared bitwise with the reference's. ``--ref-tree PATH``: ``train()``'s step of
a 757af73 checkout (its own code, in a child process) against this tree's, interleaved.

Run: ``RL_PRIOR_CACHE=... python benchmarks/profile_step.py`` (``--help``).
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from contextlib import contextmanager, nullcontext
from pathlib import Path

# isort: off
import rl_prior  # noqa: F401  first: it sets OMP_WAIT_POLICY=PASSIVE before torch loads OpenMP, as in train()
import torch

# isort: on
from hydra import compose, initialize_config_dir
from torch.utils.flop_counter import FlopCounterMode

from envs import broadcast_to_samples
from rl_prior import keys
from rl_prior.data.batching import BatchPosition, SceneBatchSampler
from rl_prior.distributions import TrajectoryMixture
from rl_prior.train import CONFIG_DIR, to_train_config
from rl_prior.training import loop
from rl_prior.training.build import build_critic, build_env, build_objective, build_policy
from rl_prior.training.checkpoint import rng_state, save_checkpoint
from rl_prior.training.data import build_data
from rl_prior.training.distributed import DistInfo, GlobalNoiseSampler
from rl_prior.training.schedule import learning_rate

NEW = hasattr(loop, "train_step")
"""This tree has this round's step; False when run with 757af73 on ``PYTHONPATH`` (its step is profiled)."""
try:
    from rl_prior.finite import inner_checks_skipped
except ImportError:  # 757af73
    inner_checks_skipped = nullcontext
MIXTURE = keys.MIXTURE_PARAMS

PHASES = (
    "batch gather/decode",
    "env.reset",
    "policy forward",
    "sampling",
    "env.step (reward)",
    "MTP loss",
    "prior loss",
    "finiteness checks",
    "backward",
    "grad clip",
    "optimizer",
    "logging (amortised)",
    "held-out curves (amortised)",
    "checkpoint (amortised)",
)


class Phases:
    """Wall and process-CPU seconds per phase, accumulated over one step."""

    def __init__(self) -> None:
        self.wall: dict[str, float] = defaultdict(float)
        self.cpu: dict[str, float] = defaultdict(float)

    @contextmanager
    def __call__(self, name: str):  # noqa: ANN204
        t0, c0 = time.perf_counter(), time.process_time()
        yield
        self.wall[name] += time.perf_counter() - t0
        self.cpu[name] += time.process_time() - c0


def main_config(overrides: list[str]):  # noqa: ANN201
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return to_train_config(compose("train", overrides=overrides))


class Job:
    """The objects of ``train()`` for ``cfg``, built the way it builds them."""

    def __init__(self, cfg, seed: int = 0) -> None:  # noqa: ANN001
        torch.manual_seed(seed)
        self.cfg = cfg
        self.device = torch.device("cpu")
        self.data = build_data(cfg, progress=False)
        data = self.data
        example = data.samples[data.train_index[:2]]
        self.env = build_env(cfg, example, data.grid)
        self.policy = build_policy(cfg, example)
        self.critic = build_critic(cfg, example)
        self.model = torch.nn.ModuleDict(
            {"policy": self.policy, **({"critic": self.critic} if self.critic is not None else {})}
        )
        self.params = list(self.model.parameters())
        self.objective = build_objective(cfg, example, data.grid, critic=self.critic)
        self.optimizer = torch.optim.Adam(self.params, lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay)
        self.noise = GlobalNoiseSampler(cfg.seed)
        self.sampler = SceneBatchSampler(data.scene_of[data.train_index], cfg.data.batch_size, cfg.seed)
        self.batches = self.sampler.iterate(BatchPosition(0, 0))
        self.curve_at = loop.curve_index(data.val_index, data.scene_of, cfg.eval_curve_actors)
        self.info = DistInfo()
        self.tmp = Path(tempfile.mkdtemp(prefix="profile_step_"))
        self.logger = loop._logger(cfg, self.tmp)
        self.step = 0

    def next_batch(self):  # noqa: ANN201
        _, local = next(self.batches)
        index = self.data.train_index[local]
        return index, self.data.samples[index]

    def draw(self, index: torch.Tensor):  # noqa: ANN201
        est = self.cfg.objective.estimator
        mine = torch.arange(len(index))
        self.noise.set_batch(self.step, len(index))
        return lambda dist: self.noise.draw(dist, mine, est.num_samples, est.rao_blackwell_modes)

    def log_row(self, losses, terms, loss, grad_norm, lr) -> None:  # noqa: ANN001
        """The logged scalars of ``train()`` (every ``log_every`` steps)."""
        row = {"step": self.step, "loss": float(loss.detach()), "grad_norm": float(grad_norm)}
        row.update({k: float(v.detach()) for k, v in losses.items() if v.numel() == 1})
        row.update({k: float(v.detach()) for k, v in terms.items()})
        row["lr"] = lr
        for k, v in row.items():
            if k != "step":
                self.logger.log_scalar(k, v, step=self.step)

    def curves(self) -> None:
        """The held-out curves of ``train()`` (every ``eval_every`` steps)."""
        loop.curve_metrics(self.policy, self.data, self.curve_at, self.cfg, self.device)

    def checkpoint(self) -> None:
        """The checkpoint of ``train()`` (every ``checkpoint_every`` steps)."""
        state = {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(), "rng": rng_state()}
        save_checkpoint(self.tmp / "checkpoint.pt", {**state, "step": self.step})


def phased_step(job: Job, t: Phases):  # noqa: ANN201
    """One step of ``train()`` (``rl_prior.training.loop.train_step``), each phase timed: the loop's own
    functions, in its order. At 757af73 (this script run with that tree on ``PYTHONPATH``): its step."""
    cfg, objective = job.cfg, job.objective
    with t("batch gather/decode"):
        index, batch = job.next_batch()
    draw = job.draw(index)
    logged = (job.step + 1) % cfg.log_every == 0
    with inner_checks_skipped():
        with t("env.reset"):
            td = job.env.reset(batch)
        with t("policy forward"):
            actors = job.policy(td)
        with t("sampling"):
            dist = loop.step_mixture(actors) if NEW else TrajectoryMixture(*(actors.get(k) for k in MIXTURE))
            with torch.no_grad():
                action, modes = draw(dist)
            stepped = broadcast_to_samples(actors, action).set(keys.SAMPLE_MODE, modes)
        with t("env.step (reward)"):
            stepped = job.env.step(stepped)
        with t("MTP loss"):
            losses = objective.mtp(actors, dist=dist) if NEW else objective.mtp(actors)
        with t("prior loss"):
            kw = {"dist": dist} if NEW else {}
            losses.update(objective.prior(stepped, actors, diagnose=logged, **kw))
        if not NEW:
            with t("finiteness checks"):
                loop.check_losses_finite(losses, actors, job.step)
        terms = loop.normalised_terms(losses, job.info)
        loss = torch.stack(list(terms.values())).sum()
        job.optimizer.zero_grad(set_to_none=True)
        with t("backward"):
            loss.backward()
        with t("grad clip"):
            grad_norm = torch.nn.utils.clip_grad_norm_(job.params, cfg.optim.grad_clip)
    with t("finiteness checks"):
        if NEW:
            loop.check_step_finite(loss, grad_norm, losses, batch, actors, job.step)
        elif not torch.isfinite(grad_norm):
            raise FloatingPointError("non-finite gradient")
    with t("optimizer"):
        lr = learning_rate(
            job.step, cfg.optim.lr, cfg.optim.steps, cfg.optim.schedule, cfg.optim.warmup_steps, cfg.optim.min_lr_ratio
        )
        for group in job.optimizer.param_groups:
            group["lr"] = lr
        job.optimizer.step()
    job.step += 1
    return losses, terms, loss, grad_norm, lr


# ---------------------------------------------------------------------------------------------- A/B
class _ReferencePool(torch.nn.Module):
    """757af73's first raster layer: ``nn.AvgPool2d(2)`` on ``raster.float()``."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.avg_pool2d(x.float(), 2)


def set_reference_pooling(job: Job, reference: bool) -> None:
    """The raster CNN's first layer as at 757af73 (``reference``) or as now (``AvgPool2x2``); no parameters."""
    if NEW:
        from rl_prior.models.encoders import AvgPool2x2

        job.policy.module.raster.features[0] = _ReferencePool() if reference else AvgPool2x2()


@contextmanager
def debug_checks(on: bool):  # noqa: ANN201
    """``RL_PRIOR_DEBUG_CHECKS`` set (every inner check, as at 757af73) or unset, for the block."""
    saved = os.environ.get("RL_PRIOR_DEBUG_CHECKS")
    os.environ["RL_PRIOR_DEBUG_CHECKS"] = "1" if on else "0"
    try:
        yield
    finally:
        if saved is None:
            del os.environ["RL_PRIOR_DEBUG_CHECKS"]
        else:
            os.environ["RL_PRIOR_DEBUG_CHECKS"] = saved


def reference_step(job: Job, index: torch.Tensor, batch) -> None:  # noqa: ANN001
    """The body of 757af73's ``train()`` loop (after the batch gather): ``step_losses``, a host sync per loss
    term before backward, backward, clip, a host sync on the gradient norm, Adam. Run it under
    ``debug_checks(True)`` for the inner checks it made (mixture, actions, rewards, estimator, MTP inputs)."""
    cfg, step = job.cfg, job.step
    logged = (step + 1) % cfg.log_every == 0
    losses, actors, _ = loop.step_losses(batch, job.env, job.policy, job.objective, job.draw(index), diagnose=logged)
    for name, value in losses.items():
        if name.startswith("loss_") and not torch.isfinite(value).all():
            raise FloatingPointError(f"step {step}: {name} is {value.item()}")
    terms = loop.normalised_terms(losses, job.info)
    loss = torch.stack(list(terms.values())).sum()
    job.optimizer.zero_grad(set_to_none=True)
    (loss * job.info.world_size).backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(job.params, cfg.optim.grad_clip)
    if not torch.isfinite(grad_norm):
        raise FloatingPointError(f"step {step}: gradient norm {grad_norm.item()}")
    o = cfg.optim
    lr = learning_rate(step, o.lr, o.steps, o.schedule, o.warmup_steps, o.min_lr_ratio)
    for group in job.optimizer.param_groups:
        group["lr"] = lr
    job.optimizer.step()
    job.step += 1


def new_step(job: Job, index: torch.Tensor, batch) -> None:  # noqa: ANN001
    """The step of ``train()`` now: ``rl_prior.training.loop.train_step``."""
    logged = (job.step + 1) % job.cfg.log_every == 0
    draw = job.draw(index)
    o = job.cfg.optim
    loop.train_step(
        batch, job.env, job.policy, job.objective, draw, job.optimizer, job.params, o, job.step, job.info,
        diagnose=logged,
    )  # fmt: skip
    job.step += 1


VARIANTS = {
    "757af73 step (reference)": (True, True, reference_step),
    "+ fused float16 2x2 pooling": (False, True, reference_step),
    "+ inner checks skipped, one host sync (train_step)": (False, False, new_step),
}
"""``name: (757af73's pooling, RL_PRIOR_DEBUG_CHECKS=1, step)``: each row adds one change to the one above."""


def run_variant(job: Job, name: str, index: torch.Tensor, batch) -> None:  # noqa: ANN001
    reference_pool, checks, step = VARIANTS[name]
    set_reference_pooling(job, reference_pool)
    with debug_checks(checks):
        step(job, index, batch)


def compare_gradients(job: Job) -> dict[str, tuple[bool, float]]:
    """Each variant's gradient and updated weights from the same state on the same batch against the
    reference's: ``name: (bit-identical, max relative difference of the gradients)``."""
    index, batch = job.next_batch()
    state = (job.step, copy.deepcopy(job.model.state_dict()), copy.deepcopy(job.optimizer.state_dict()))
    results, reference = {}, None
    for name in VARIANTS:
        job.step = state[0]
        job.model.load_state_dict(state[1])
        job.optimizer.load_state_dict(copy.deepcopy(state[2]))
        run_variant(job, name, index, batch.clone())
        grads = [p.grad.clone() for p in job.params]
        weights = [p.detach().clone() for p in job.params]
        if reference is None:
            reference = grads, weights
        same = all(torch.equal(a, b) for a, b in zip(grads + weights, reference[0] + reference[1], strict=True))
        rel = max(((a - b).norm() / b.norm().clamp_min(1e-30)).item() for a, b in zip(grads, reference[0], strict=True))
        results[name] = (same, rel)
    set_reference_pooling(job, False)
    return results


def ab(job: Job, threads: list[int], rounds: int) -> None:
    """The variants interleaved, round by round on the same batch (drift hits them alike): median ms."""
    print("\n## A/B: each change, interleaved in one process (same batches; the batch gather excluded)")
    for name, (same, rel) in compare_gradients(job).items():
        print(f"gradient and weights after one step, {name}: bit-identical {same}, max rel. diff {rel:.1e}")
    for n in threads:
        torch.set_num_threads(n)
        times: dict[str, list[tuple[float, float]]] = {name: [] for name in VARIANTS}
        index, batch = job.next_batch()
        for name in VARIANTS:  # warm-up
            run_variant(job, name, index, batch.clone())
        for _ in range(rounds):
            index, batch = job.next_batch()
            for name in VARIANTS:
                b = batch.clone()
                t0, c0 = time.perf_counter(), time.process_time()
                run_variant(job, name, index, b)
                times[name].append((time.perf_counter() - t0, time.process_time() - c0))
        set_reference_pooling(job, False)
        med = {name: statistics.median(w for w, _ in v) * 1e3 for name, v in times.items()}
        cpu = {name: statistics.median(c for _, c in v) * 1e3 for name, v in times.items()}
        ref = med[next(iter(VARIANTS))]
        print(f"\n{n} thread(s), {rounds} rounds; load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
        print("| step | wall ms (median) | CPU ms (median) | reference / this | row above / this |")
        print("|---|---:|---:|---:|---:|")
        above = ref
        for name in VARIANTS:
            print(f"| {name} | {med[name]:.1f} | {cpu[name]:.1f} | {ref / med[name]:.2f} | {above / med[name]:.2f} |")
            above = med[name]


def child(args: argparse.Namespace) -> None:
    """``--ref-tree``'s worker: this tree's step (``train_step``, or 757af73's body where there is none) on the
    main job's batches; each stdin line ``THREADS STEPS`` answers the median wall and CPU ms of that many steps."""
    job = Job(main_config(args.overrides))
    step = new_step if NEW else reference_step
    for n in (1, 2):
        torch.set_num_threads(n)
        step(job, *job.next_batch())
    print("ready", flush=True)
    for line in sys.stdin:
        n, steps = map(int, line.split())
        torch.set_num_threads(n)
        wall, cpu = [], []
        for _ in range(steps):
            index, batch = job.next_batch()
            t0, c0 = time.perf_counter(), time.process_time()
            step(job, index, batch)
            wall.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.process_time() - c0) * 1e3)
        print(statistics.median(wall), statistics.median(cpu), flush=True)


def cross_tree(args: argparse.Namespace) -> None:
    """This tree's step against ``--ref-tree``'s (a checkout of 757af73), one child process each, driven
    round by round from here: the real old code, not a flag."""
    here = str(Path(__file__).resolve().parents[1])
    children = {}
    for label, tree in (("757af73 tree", args.ref_tree), ("this tree", here)):
        env = {**os.environ, "PYTHONPATH": tree}
        argv = [sys.executable, __file__, "--child", *args.overrides]
        children[label] = subprocess.Popen(argv, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        for c in children.values():
            assert c.stdout.readline().strip() == "ready"
        ms: dict[tuple[str, int], list[list[float]]] = defaultdict(list)
        for _ in range(args.rounds):
            for n in args.threads:
                for label, c in children.items():
                    c.stdin.write(f"{n} {args.child_steps}\n")
                    c.stdin.flush()
                    ms[(label, n)].append([float(x) for x in c.stdout.readline().split()])
    finally:
        for c in children.values():
            c.stdin.close()
            c.wait()
    print(f"\n## {args.ref_tree} against this tree: train()'s step, {args.rounds} rounds x {args.child_steps} steps")
    print("load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    print("| threads | 757af73 wall ms | this tree wall ms | ratio | 757af73 CPU ms | this tree CPU ms | ratio |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for n in args.threads:
        (old, old_cpu), (new, new_cpu) = (
            [statistics.median(v[i] for v in ms[(label, n)]) for i in (0, 1)] for label in children
        )
        cpu = f"{old_cpu:.1f} | {new_cpu:.1f} | {old_cpu / new_cpu:.2f}"
        print(f"| {n} | {old:.1f} | {new:.1f} | {old / new:.2f} | {cpu} |")


def matmul_peak(threads: int, n: int = 2048, repeats: int = 5) -> tuple[float, float]:
    """float32 flop per wall second and per CPU second (all threads) of an ``n x n`` matmul at ``threads``
    threads, best of ``repeats``: the per-CPU-second figure is the steadier on a loaded machine."""
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    times = []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        a @ b
        times.append((time.perf_counter() - t0, time.process_time() - c0))
    return 2 * n**3 / min(w for w, _ in times), 2 * n**3 / max(min(c for _, c in times), 1e-9)


def step_flops(job: Job) -> tuple[int, dict[str, int]]:
    """FLOPs (matmul and convolution) of one step's forward, losses and backward, and the top operators."""
    _, batch = job.next_batch()
    counter = FlopCounterMode(display=False)
    with counter:
        actors = job.policy(job.env.reset(batch))
        dist = TrajectoryMixture(*(actors.get(k) for k in keys.MIXTURE_PARAMS))
        with torch.no_grad():
            action, modes = job.draw(torch.arange(batch.batch_size[0]))(dist)
        stepped = job.env.step(broadcast_to_samples(actors, action).set(keys.SAMPLE_MODE, modes))
        losses = job.objective(actors, stepped)
        sum(v for k, v in losses.items() if k.startswith("loss_")).backward()
    job.optimizer.zero_grad(set_to_none=True)
    per_op = {str(op): n for op, n in counter.get_flop_counts().get("Global", {}).items()}
    return counter.get_total_flops(), per_op


def estimator_flops(b: int, s: int, k: int, t: int) -> float:
    """Elementwise flop of the prior's per-waypoint mixture log-density, forward and backward, by hand:
    ``S x B x K x T`` bivariate log-densities, about 12 flop each forward (offsets, whitening, square, exp,
    log-sum-exp) and about 20 backward (``rl_prior.distributions._MixtureLogProb``)."""
    return s * b * k * t * (12 + 20)


def profile(job: Job, threads: int, steps: int) -> dict[str, tuple[float, float]]:
    """Per phase ``(wall ms, CPU ms)`` per step, median over ``steps`` steps; the periodic phases timed once
    each (as ``train()`` runs them: one logged step's scalars, one curve evaluation, one checkpoint) and
    divided by their period."""
    torch.set_num_threads(threads)
    per_step = {name: ([], []) for name in PHASES}
    for _ in range(2):  # warm-up
        phased_step(job, Phases())
    logged, diagnosed = None, ([], [])  # a logged step's prior loss adds the estimator-variance diagnostic
    for _ in range(steps):
        t = Phases()
        out = phased_step(job, t)
        is_logged = job.step % job.cfg.log_every == 0
        logged = out if is_logged else logged
        for name in PHASES:
            if "amortised" not in name:
                target = diagnosed if is_logged and name == "prior loss" else per_step[name]
                target[0].append(t.wall[name] * 1e3)
                target[1].append(t.cpu[name] * 1e3)
    logged = logged or out
    cfg = job.cfg
    if diagnosed[0]:  # the diagnostic's extra cost, once per log_every steps, goes to logging
        for i in (0, 1):
            extra = statistics.median(diagnosed[i]) - statistics.median(per_step["prior loss"][i])
            per_step["logging (amortised)"][i].append(extra / cfg.log_every)
    for name, every, fn in (
        ("logging (amortised)", cfg.log_every, lambda: job.log_row(*logged)),
        ("held-out curves (amortised)", cfg.eval_every, job.curves),
        ("checkpoint (amortised)", cfg.checkpoint_every, job.checkpoint),
    ):
        t = Phases()
        with t(name):
            fn()
        for i, v in ((0, t.wall[name]), (1, t.cpu[name])):
            per_step[name][i].append(v * 1e3 / every if every > 0 else 0.0)
    amortised = {name: (sum(w), sum(c)) for name, (w, c) in per_step.items() if "amortised" in name}
    return {
        name: amortised.get(name) or (statistics.median(w), statistics.median(c)) for name, (w, c) in per_step.items()
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20, help="timed steps per thread count")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--ab", action="store_true", help="only the interleaved A/B of this round's changes")
    parser.add_argument("--rounds", type=int, default=15, help="--ab / --ref-tree: interleaved rounds")
    parser.add_argument("--ref-tree", help="also time train()'s step of this checkout (757af73) in a child")
    parser.add_argument("--child-steps", type=int, default=3, help="--ref-tree: steps per round and child")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of the training config")
    args = parser.parse_args()
    if args.child:
        return child(args)
    cfg = main_config(args.overrides)
    job = Job(cfg)
    if args.ab or args.ref_tree:
        if args.ab:
            ab(job, args.threads, args.rounds)
        if args.ref_tree:
            cross_tree(args)
        return None
    est = cfg.objective.estimator
    b, s = cfg.data.batch_size, est.num_samples
    print(f"main job's step: {cfg.experiment}, B={b}, S={s}, {est.name}, data {job.data.cache_path}")
    print("load average (1, 5, 15 min) at start: " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    flops, per_op = step_flops(job)
    prof = {n: profile(job, n, args.steps) for n in args.threads}
    peaks = {n: matmul_peak(n) for n in args.threads}
    print("load average (1, 5, 15 min) at end: " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    cols = " | ".join(f"{n} thr wall ms | {n} thr CPU ms | {n} thr share" for n in args.threads)
    print(f"\n| phase | {cols} |")
    print("|---|" + "---:|" * (3 * len(args.threads)))
    totals = {n: sum(w for w, _ in prof[n].values()) for n in args.threads}
    for name in PHASES:
        cells = " | ".join(
            f"{prof[n][name][0]:.1f} | {prof[n][name][1]:.1f} | {prof[n][name][0] / totals[n]:.0%}"
            for n in args.threads
        )
        print(f"| {name} | {cells} |")
    cells = " | ".join(
        f"**{totals[n]:.1f}** | **{sum(c for _, c in prof[n].values()):.1f}** | 100%" for n in args.threads
    )
    print(f"| **step (sum of medians)** | {cells} |")
    top = sorted(per_op.items(), key=lambda kv: -kv[1])[:4]
    k, t = cfg.model.num_modes, cfg.model.num_waypoints
    est_flops = estimator_flops(b, s, k, t)
    print(f"\nFLOPs of forward + losses + backward (FlopCounterMode, matmul/conv only): {flops:.3g}")
    print("  top: " + ", ".join(f"{op} {n:.2g}" for op, n in top))
    print(f"  + the estimator's elementwise log-densities (by hand, not counted above): {est_flops:.3g}")
    total_flops = flops + est_flops
    for n in args.threads:
        phases = ("policy forward", "MTP loss", "prior loss", "backward")
        compute_ms = sum(prof[n][p][0] for p in phases)
        compute_cpu_ms = sum(prof[n][p][1] for p in phases)
        step_s, step_cpu_s = totals[n] / 1e3, sum(c for _, c in prof[n].values()) / 1e3
        peak, peak_cpu = peaks[n]
        print(
            f"{n} thread(s): matmul peak {peak / 1e9:.1f} Gflop/s ({peak_cpu / 1e9:.1f} per CPU-s); step "
            f"{total_flops / step_s / 1e9:.2f} Gflop/s = {total_flops / step_s / peak:.1%} of peak "
            f"({total_flops / step_cpu_s / peak_cpu:.1%} per CPU-s); forward+losses+backward alone "
            f"{total_flops / (compute_ms / 1e3) / 1e9:.2f} Gflop/s "
            f"({total_flops / (compute_cpu_ms / 1e3) / peak_cpu:.1%} of peak per CPU-s); floor (all of it at "
            f"peak) {total_flops / peak * 1e3:.1f} ms vs {totals[n]:.1f} ms"
        )
        bound = max((p for p in PHASES), key=lambda p: prof[n][p][0])
        print(f"  largest phase at {n} thread(s): {bound} ({prof[n][bound][0] / totals[n]:.0%})")


if __name__ == "__main__":
    main()
