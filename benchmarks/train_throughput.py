"""Training throughput of the predictor: actors per second, MTP only vs MTP + the REINFORCE prior.

Real samples (the simulator source's cache, built if absent), the default predictor, S samples per actor,
interleaved steps in one process (median), on CPU and on CUDA when present. The prior's overhead is the
ratio of the step times. Run: ``python benchmarks/train_throughput.py`` (``--help``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from hydra import compose, initialize_config_dir

from rl_prior.objectives import total_loss
from rl_prior.train import CONFIG_DIR, to_train_config
from rl_prior.training.build import build_env, build_objective, build_policy
from rl_prior.training.data import RunData, build_data
from rl_prior.training.distributed import GlobalNoiseSampler
from rl_prior.training.loop import step_losses


def make_step(experiment: str, overrides: list[str], data: RunData, device: torch.device):  # noqa: ANN201
    """The training loop's own step (``step_losses``, then backward and Adam) for ``experiment``."""
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = to_train_config(compose("train", overrides=[f"experiment={experiment}", *overrides]))
    example = data.samples[data.train_index[:2]].to(device)
    env = build_env(cfg, example, data.grid)
    policy = build_policy(cfg, example).to(device)
    objective = build_objective(cfg, example, data.grid).to(device)
    opt = torch.optim.Adam([*policy.parameters(), *objective.parameters()], lr=1e-4)
    noise, est = GlobalNoiseSampler(0), cfg.objective.estimator

    def step(batch) -> None:  # noqa: ANN001
        noise.set_batch(0, batch.batch_size[0])
        positions = torch.arange(batch.batch_size[0], device=device)
        losses, _, _ = step_losses(
            batch, env, policy, objective, lambda d: noise.draw(d, positions, est.num_samples, est.rao_blackwell_modes)
        )
        opt.zero_grad()
        total_loss(losses).backward()
        opt.step()

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--samples", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--scenarios", type=int, default=8)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    overrides = [f"data.num_scenarios={args.scenarios}", f"objective.estimator.num_samples={args.samples}"]
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = to_train_config(compose("train", overrides=overrides))
    data = build_data(cfg, progress=False)
    devices = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])
    print(f"B={args.batch} S={args.samples} threads={args.threads} repeats={args.repeats} (median step time)")
    print("| device | step | ms | actors/s | / MTP only |")
    print("|---|---|---:|---:|---:|")
    for device in devices:
        batch = data.samples[data.train_index[: args.batch]].to(device)
        steps = {
            "MTP only": make_step("mtp_only", overrides, data, device),
            f"MTP + REINFORCE prior (S={args.samples})": make_step("reinforce_reach_route", overrides, data, device),
        }
        times: dict[str, list[float]] = {name: [] for name in steps}
        for fn in steps.values():
            fn(batch.clone(False))
        for _ in range(args.repeats):
            for name, fn in steps.items():
                if device.type == "cuda":
                    torch.cuda.synchronize()
                t0 = time.perf_counter()
                fn(batch.clone(False))
                if device.type == "cuda":
                    torch.cuda.synchronize()
                times[name].append(time.perf_counter() - t0)
        med = {name: statistics.median(v) for name, v in times.items()}
        base = med["MTP only"]
        for name, t in med.items():
            print(f"| {device.type} | {name} | {t * 1e3:.1f} | {batch.batch_size[0] / t:.0f} | {t / base:.2f} |")


if __name__ == "__main__":
    main()
