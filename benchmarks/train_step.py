"""Training-step time of the prior estimator against TorchRL's stock REINFORCE path, and the prior's overhead.

B actors, K modes, T waypoints, S samples per actor, a small MLP policy, the reachable-lanes reward (Eq. 1) on
actor-frame masks. Compared in one process, interleaved, median of repeated steps (wall time, and the
process CPU time of all threads, steadier on a shared machine; the load average is printed beside them):

- stock: ``ProbabilisticActor(num_samples=S)`` samples, then ``ReinforceLoss`` re-runs the policy on the
  ``[S, B]`` batch to get log-probs (advantage = leave-one-out, given to it precomputed);
- ours: the training loop's own step (``rl_prior.training.loop.step_losses``: ``env.reset`` -> one policy
  forward -> S samples -> ``env.step`` on the stride-0 ``[S, B]`` view -> ``PriorPolicyGradientLoss``) with the
  same estimator (trajectory, leave-one-out: checked here to give the same gradient on the same samples), and
  with the library default and Rao-Blackwell;
- MTP only vs MTP + prior (the library default): the prior's overhead.

Run: ``python benchmarks/train_step.py`` (``--help`` for sizes).

``--load``: the main job's step form (MTP + prior, waypoint, LOO) under a CPU burner (one other process,
``python -c 'while True: pass'``, unpinned, keeping one core busy) against the same without it, for 1 and 2
torch threads, each with OpenMP's default wait policy (what ran before) and with ``OMP_WAIT_POLICY=PASSIVE``
(what ``import rl_prior`` now sets; OpenMP reads it when torch loads it, so each policy runs in its own child
process). The new default is PASSIVE with ``threads=auto``, the usable cores (``rl_prior.training.threads``).
Ratios are against the quiet 2-thread default-policy step.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import ValueOperator
from torchrl.objectives import ReinforceLoss

from envs import PriorForecastEnv
from rl_prior import keys
from rl_prior.constants import PAPER_BETA, PAPER_GAMMA
from rl_prior.distributions import TrajectoryMixture
from rl_prior.grid import RasterGrid
from rl_prior.models import make_actor
from rl_prior.objectives import (
    EstimatorConfig,
    MTPLoss,
    PriorForecastObjective,
    PriorPolicyGradientLoss,
    policy_gradient_surrogate,
    sample_baseline,
    stratified_modes,
    total_loss,
)
from rl_prior.rewards import REACHABLE_LANES_ONLY, PriorReward
from rl_prior.training.loop import step_losses
from rl_prior.training.threads import usable_cores

MAIN_STEP = "MTP + prior (waypoint, LOO)"
"""The step form of the main job (the library default estimator), the one ``--load`` times."""


class MixtureHead(torch.nn.Module):
    """A small MLP from a flat context to ``TrajectoryMixture`` parameters."""

    def __init__(self, in_dim: int, k: int, t: int, hidden: int) -> None:
        super().__init__()
        self.k, self.t = k, t
        self.net = torch.nn.Sequential(
            torch.nn.Linear(in_dim, hidden),
            torch.nn.ReLU(),
            torch.nn.Linear(hidden, hidden),
            torch.nn.ReLU(),
            torch.nn.Linear(hidden, k + k * t * 5),
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.net(x)
        raw = out[..., self.k :].unflatten(-1, (self.k, self.t, 5))
        d = TrajectoryMixture.from_raw(out[..., : self.k], raw, validate_args=False)
        return d.logits, d.loc, d.scale_tril


def lane_batch(b: int, t: int, grid: RasterGrid, in_dim: int) -> TensorDict:
    """Actors on a straight 3.5 m lane (x forward) with a ground truth along it."""
    centres = grid.pixel_centers()
    mask = (centres[..., 1].abs() < 1.75).expand(b, *grid.shape).clone()
    speed = torch.rand(b, 1) * 15
    future = torch.stack([torch.linspace(0, 5, t).expand(b, t) * speed, torch.zeros(b, t)], -1)
    return TensorDict(
        {
            keys.HISTORY: torch.randn(b, in_dim),
            keys.REACHABLE_MASK: mask,
            keys.FUTURE: future,
            keys.FUTURE_VALID: torch.ones(b, t, dtype=torch.bool),
        },
        [b],
    )


def timed(fn, repeats: int) -> list[tuple[float, float]]:
    """``(wall s, process CPU s)`` of each call: the CPU time (all threads) is steadier on a loaded machine."""
    out = []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        out.append((time.perf_counter() - t0, time.process_time() - c0))
    return out


def build_steps(args: argparse.Namespace) -> tuple[dict[str, Callable[[], None]], float]:
    """``({row: one training step}, gradient check)``: the rows of the table, on one seeded batch."""
    torch.manual_seed(0)
    b, k, t, s = args.batch, args.modes, args.waypoints, args.samples
    grid = RasterGrid()
    reward = PriorReward(grid, REACHABLE_LANES_ONLY)
    head = MixtureHead(args.in_dim, k, t, args.hidden)
    policy = TensorDictModule(head, in_keys=[keys.HISTORY], out_keys=list(keys.MIXTURE_PARAMS))
    opt = torch.optim.Adam(head.parameters(), lr=1e-4)
    batch = lane_batch(b, t, grid, args.in_dim)

    # ---- stock TorchRL path
    actor = make_actor(policy, num_samples=s)  # the library's ProbabilisticActor over TrajectoryMixture
    critic = ValueOperator(torch.nn.Linear(args.in_dim, 1), in_keys=[keys.HISTORY])
    stock_loss = ReinforceLoss(actor, critic, functional=False)

    def stock_step() -> None:
        td = batch.clone(False)
        with torch.no_grad():
            td = actor(td)  # [S, B]: samples (one forward on [B], expanded)
        returns = reward(td.get(keys.ACTION), batch).sum(-1)  # [S, B]
        adv = returns - sample_baseline(returns, "leave_one_out")
        td = td.exclude(*keys.MIXTURE_PARAMS)  # ReinforceLoss recomputes them on [S, B]
        td.set("advantage", adv.unsqueeze(-1))
        td.set("value_target", returns.unsqueeze(-1))
        loss = stock_loss(td)["loss_actor"] * 0.1
        opt.zero_grad()
        loss.backward()
        opt.step()

    env = PriorForecastEnv(batch, T=t, grid=grid, reward=reward)

    def ours(config: EstimatorConfig | None, mtp: bool = True):
        prior = None if config is None else PriorPolicyGradientLoss(config, gamma=PAPER_GAMMA)
        objective = PriorForecastObjective(MTPLoss(PAPER_BETA) if mtp else None, prior)

        def sample(dist: TrajectoryMixture) -> tuple[torch.Tensor, torch.Tensor]:
            if config.rao_blackwell_modes:
                n = config.num_samples // k
                return dist.sample_stratified(n), stratified_modes(n * k, k)[:, None].expand(n * k, b)
            return dist.sample((config.num_samples,)), torch.zeros(config.num_samples, b, dtype=torch.long)

        def step() -> None:
            losses, _, _ = step_losses(batch.clone(False), env, policy, objective, sample)
            opt.zero_grad()
            total_loss(losses).backward()
            opt.step()

        return step

    # the same gradient on the same samples: stock actor loss vs our trajectory / leave-one-out surrogate
    with torch.no_grad():  # samples are data, as from a collector
        td = actor(batch.clone(False))
    samples = td.get(keys.ACTION)
    returns = reward(samples, batch).sum(-1)
    adv = returns - sample_baseline(returns, "leave_one_out")
    td_stock = td.exclude(*keys.MIXTURE_PARAMS).set("advantage", adv.unsqueeze(-1)).set("value_target", adv[..., None])
    g_stock = torch.autograd.grad(stock_loss(td_stock)["loss_actor"], list(head.parameters()))
    params = policy(batch.clone(False))
    dist = TrajectoryMixture(*(params.get(key) for key in keys.MIXTURE_PARAMS))
    same = EstimatorConfig(s, "trajectory", "leave_one_out")
    surrogate = policy_gradient_surrogate(dist, samples, reward(samples, batch), same)
    g_ours = torch.autograd.grad(surrogate, list(head.parameters()))
    max_rel = max(((a - c).norm() / c.norm().clamp_min(1e-12)).item() for a, c in zip(g_ours, g_stock, strict=True))

    rb_samples = (s // k) * k
    steps = {
        "stock ProbabilisticActor + ReinforceLoss (trajectory, LOO)": stock_step,
        "ours: trajectory, LOO (same gradient)": ours(EstimatorConfig(s, "trajectory", "leave_one_out"), mtp=False),
        "ours: waypoint, LOO": ours(EstimatorConfig(s, "waypoint", "leave_one_out"), mtp=False),
        f"ours: waypoint, LOO, Rao-Blackwell (S={rb_samples})": ours(
            EstimatorConfig(rb_samples, "waypoint", "leave_one_out", rao_blackwell_modes=True), mtp=False
        ),
        "MTP only": ours(None),
        "MTP + prior (waypoint, LOO)": ours(EstimatorConfig(s, "waypoint", "leave_one_out")),
        f"MTP + prior (waypoint, LOO, Rao-Blackwell, S={rb_samples})": ours(
            EstimatorConfig(rb_samples, "waypoint", "leave_one_out", rao_blackwell_modes=True)
        ),
    }
    return steps, max_rel


def load_child(args: argparse.Namespace) -> None:
    """One wait policy (this process's environment), driven over stdin: each line ``THREADS`` times
    ``--load-steps`` steps of the main step at that thread count and answers the ms per step."""
    step = build_steps(args)[0][MAIN_STEP]
    for n in (1, 2):  # warm-up per count (OpenMP resizes its pool)
        torch.set_num_threads(n)
        step()
    print("ready", flush=True)
    for line in sys.stdin:
        torch.set_num_threads(int(line))
        t0 = time.perf_counter()
        for _ in range(args.load_steps):
            step()
        print((time.perf_counter() - t0) / args.load_steps * 1e3, flush=True)


def load_table(args: argparse.Namespace) -> None:
    """Start one ``load_child`` per wait policy, then time every (policy, threads) quiet and under a burner,
    interleaved round by round so that the machine's other load drifts over all of them alike."""
    policies = ("default", "PASSIVE")
    children = {}
    for policy in policies:
        env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
        if policy != "default":
            env["OMP_WAIT_POLICY"] = policy
        argv = [sys.executable, __file__, "--load-child", "--load-steps", str(args.load_steps)]
        argv += ["--batch", str(args.batch), "--samples", str(args.samples)]
        children[policy] = subprocess.Popen(argv, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    for child in children.values():
        assert child.stdout.readline().strip() == "ready"
    ms: dict[tuple[str, str, int], list[float]] = {}
    loads: dict[str, list[float]] = {"quiet": [], "burner": []}
    try:
        for _ in range(args.repeats):
            for phase in ("quiet", "burner"):
                burner = None
                if phase == "burner":
                    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
                    time.sleep(1.0)  # running before the timing starts, as a job that was there first
                try:
                    for policy, child in children.items():
                        for n in (1, 2):
                            child.stdin.write(f"{n}\n")
                            child.stdin.flush()
                            ms.setdefault((policy, phase, n), []).append(float(child.stdout.readline()))
                finally:
                    if burner is not None:
                        burner.kill()
                        burner.wait()
                loads[phase].append(os.getloadavg()[0])
    finally:
        for child in children.values():
            child.stdin.close()
            child.wait()
    med = {key: statistics.median(v) for key, v in ms.items()}
    default = ("PASSIVE", usable_cores())
    print(f"B={args.batch} S={args.samples} {MAIN_STEP}, median of {args.repeats} rounds x {args.load_steps} steps")
    print(f"usable cores {usable_cores()}; burner: one unpinned `while True: pass` process; * the new default")
    base = med[("default", "quiet", 2)]
    head = (
        f"| {'OMP_WAIT_POLICY':15s} | {'threads':7s} | {'quiet ms':>8s} | {'burner ms':>9s} | {'burner / quiet':>14s} |"
    )
    print(head + f" {'burner / quiet 2 thr default':>28s} |")
    print(f"|{'-' * 17}|{'-' * 9}|{'-' * 10}|{'-' * 11}|{'-' * 16}|{'-' * 30}|")
    for policy in policies:
        for n in (1, 2):
            label = f"{n}" + (" *" if (policy, n) == default else "")
            quiet, loaded = med[(policy, "quiet", n)], med[(policy, "burner", n)]
            print(
                f"| {policy:15s} | {label:7s} | {quiet:8.1f} | {loaded:9.1f} | {loaded / quiet:14.2f} |"
                f" {loaded / base:28.2f} |"
            )
    spans = ", ".join(f"{phase} {min(v):.1f}-{max(v):.1f}" for phase, v in loads.items())
    print(f"1-min load average over the rounds: {spans}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--modes", type=int, default=16)
    parser.add_argument("--waypoints", type=int, default=11)
    parser.add_argument("--samples", type=int, default=50)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--in-dim", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--load", action="store_true", help="the main step with and without a CPU burner")
    parser.add_argument("--load-steps", type=int, default=5, help="--load: steps per timed block")
    parser.add_argument("--load-child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.load:
        return load_table(args)
    if args.load_child:
        return load_child(args)
    torch.set_num_threads(args.threads)
    steps, max_rel = build_steps(args)
    b, k, t, s = args.batch, args.modes, args.waypoints, args.samples
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in steps}
    for fn in steps.values():  # warm-up
        fn()
    for _ in range(args.repeats):  # interleaved, so drift hits every row alike
        for name, fn in steps.items():
            times[name] += timed(fn, 1)
    med = {name: statistics.median(w for w, _ in v) * 1e3 for name, v in times.items()}
    cpu = {name: statistics.median(c for _, c in v) * 1e3 for name, v in times.items()}
    stock = med["stock ProbabilisticActor + ReinforceLoss (trajectory, LOO)"]
    mtp = med["MTP only"]
    print(f"B={b} K={k} T={t} S={s} hidden={args.hidden} threads={args.threads} repeats={args.repeats}")
    print(f"gradient check, ours vs stock on the same samples: max relative difference {max_rel:.2e}")
    print("load average (1, 5, 15 min): " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    head = f"| {'step':62s} | {'ms (median)':>11s} | {'stock / this':>12s} | {'this / MTP only':>15s} |"
    print(head + f" {'CPU ms (median)':>15s} |")
    print(f"|{'-' * 64}|{'-' * 13}|{'-' * 14}|{'-' * 17}|{'-' * 17}|")
    for name, ms in med.items():
        print(f"| {name:62s} | {ms:11.1f} | {stock / ms:12.2f} | {ms / mtp:15.2f} | {cpu[name]:15.1f} |")


if __name__ == "__main__":
    main()
