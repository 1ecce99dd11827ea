"""The main job's training rate as one process of two threads, as two single-thread processes (``processes=2``,
``rl_prior.training.launch``), and with ``--ref-tree PATH`` as an older checkout's ``train()`` runs it: the
measurement behind ``processes=0`` (auto) and issue 23's step target (>= 2x 4db2d5f's step at 2 threads).

Each configuration is ``python -m rl_prior.train`` in its own child process on the main job's model and
batch (B = 64 actors; the real predictor, MTP + the REINFORCE prior), on the first ``--scenarios`` simulated
scenarios of a SUMO source (this tree: each ``--source``; the reference tree: its own default, which was today's
``uncalibrated``), without the held-out curves (``eval_every=0``: the step alone). A rate is the median over
the run's ``log_every``-step blocks (the first dropped: start-up), in steps/s of the global batch; rounds
interleave every configuration, and the table gives the median over rounds with the ratio to the reference
(``--ref-tree``; else this tree's one process of two threads on the first source). The last column is each
run's wall time outside its blocks (start-up, the samples' load; a block's time leaves out a held-out curve at its
end): ``--eval-every N`` logs the curves every N steps (the main job: 100; 10 makes their cost stand out of the
start-up's noise) and that column then holds them. ``--ref-overrides`` configures the reference (default: one
process of two threads).

    python benchmarks/train_processes.py [--ref-tree PATH] [--steps 120] [--rounds 2] [--source uncalibrated ...]
        [--eval-every 10] [--ref-overrides threads=0 processes=2 data/sumo=calibrated_drivers]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent
LOG_EVERY = 10


def rate(
    tree: Path, overrides: list[str], steps: int, scratch: Path, name: str, eval_every: int = 0
) -> tuple[float, float]:
    """Steps/s of one run of ``tree``'s ``train()`` (its CLI) with ``overrides`` (the median block's; a block's
    time leaves out a held-out curve computed at its end), and the seconds of the run outside its blocks:
    start-up, the samples' load and, with ``eval_every``, the curves."""
    run_dir = scratch / "runs" / name
    common = [
        f"optim.steps={steps}",
        f"log_every={LOG_EVERY}",
        "evaluate=false",
        f"eval_every={eval_every}",
        "progress=false",
        "logger=none",
        "resume=false",
        f"checkpoint_every={steps}",
        f"data.cache_root={scratch / 'cache' / tree.name}",
        f"run_dir={run_dir}",
    ]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    env.pop("OMP_NUM_THREADS", None)
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "rl_prior.train", *common, *overrides], cwd=tree, env=env, capture_output=True, text=True
    )
    wall = time.perf_counter() - start
    if done.returncode:
        raise RuntimeError(f"{name} failed:\n{done.stderr[-3000:]}")
    history = torch.load(run_dir / "checkpoint.pt", weights_only=False)["history"]
    rates = [row["actors_per_s"] / 64 for row in history]  # the blocks' nominal 64-actor steps
    outside = wall - sum(LOG_EVERY / r for r in rates)  # every block holds LOG_EVERY steps
    return statistics.median(rates[1:]), outside  # the first block: start-up


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ref-tree", type=Path, help="an older checkout (e.g. 4db2d5f) to time beside this tree")
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--scenarios", type=int, default=20)
    parser.add_argument("--source", nargs="+", default=["uncalibrated"], help="data/sumo=<name> of this tree")
    parser.add_argument("--eval-every", type=int, default=0, help="held-out curves every N steps (main job: 100)")
    parser.add_argument("--ref-overrides", nargs="+", default=["threads=2"], help="the reference tree's config")
    args = parser.parse_args()
    if args.eval_every % LOG_EVERY:
        parser.error(f"--eval-every must be a multiple of {LOG_EVERY} (the rate's blocks)")
    data = [f"data.num_scenarios={args.scenarios}", "data.workers=2"]
    configs: dict[str, tuple[Path, list[str]]] = {}
    if args.ref_tree is not None:
        configs[f"{args.ref_tree.name}, {' '.join(args.ref_overrides)}"] = (
            args.ref_tree.resolve(),
            [*data, *args.ref_overrides],
        )
    for source in args.source:
        mine = [*data, f"data/sumo={source}"]
        configs[f"this tree ({source}), 1 process x 2 threads"] = (REPO, [*mine, "threads=2", "processes=1"])
        configs[f"this tree ({source}), 2 processes x 1 thread"] = (REPO, [*mine, "threads=0", "processes=2"])
    rates: dict[str, list[float]] = {name: [] for name in configs}
    outside: dict[str, list[float]] = {name: [] for name in configs}
    loads = []
    with tempfile.TemporaryDirectory(prefix="rl_prior_processes_") as tmp:
        scratch = Path(tmp)
        for i, (tree, overrides) in enumerate(configs.values()):  # the caches, outside the timings
            rate(tree, overrides, 2 * LOG_EVERY, scratch, f"warm{i}")
        for _ in range(args.rounds):
            for i, (name, (tree, overrides)) in enumerate(configs.items()):
                steps_per_s, seconds = rate(tree, overrides, args.steps, scratch, f"run{i}", args.eval_every)
                rates[name].append(steps_per_s)
                outside[name].append(seconds)
                loads.append(os.getloadavg()[0])
    base = statistics.median(next(iter(rates.values())))
    print("| configuration | steps/s (median over rounds) | rounds | / first row | s outside the steps |")
    print("| --- | ---: | --- | ---: | ---: |")
    for name, values in rates.items():
        median = statistics.median(values)
        cells = f"| {name} | {median:.2f} | {' '.join(f'{v:.2f}' for v in values)} | {median / base:.2f} |"
        print(f"{cells} {statistics.median(outside[name]):.1f} ({' '.join(f'{v:.1f}' for v in outside[name])}) |")
    curves = f", curves every {args.eval_every} steps" if args.eval_every else ""
    load = f"{min(loads):.1f}-{max(loads):.1f}"
    print(f"1-min load average {load}; {args.steps} steps, {args.scenarios} scenarios{curves}")


if __name__ == "__main__":
    main()
