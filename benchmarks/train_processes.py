"""The main job's training rate as one process of two threads, as two single-thread processes (``processes=2``,
``rl_prior.training.launch``), and with ``--ref-tree PATH`` as an older checkout's ``train()`` runs it: the
measurement behind ``processes=0`` (auto) and issue 23's step target (>= 2x 4db2d5f's step at 2 threads).

Each configuration is ``python -m rl_prior.train`` in its own child process on the main job's model and
batch (B = 64 actors; the real predictor, MTP + the REINFORCE prior), on the first ``--scenarios`` simulated
scenarios of a SUMO source (this tree: each ``--source``; the reference tree: its own default, which was today's
``uncalibrated``), without the held-out curves (``eval_every=0``: the step alone). A rate is the median over
the run's ``log_every``-step blocks (the first dropped: start-up), in steps/s of the global batch; rounds
interleave every configuration, and the table gives the median over rounds with the ratio to the reference
(``--ref-tree``; else this tree's one process of two threads on the first source).

    python benchmarks/train_processes.py [--ref-tree PATH] [--steps 120] [--rounds 2] [--source uncalibrated ...]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent
LOG_EVERY = 10


def rate(tree: Path, overrides: list[str], steps: int, scratch: Path, name: str) -> float:
    """Median steps/s of one run of ``tree``'s ``train()`` (its CLI) with ``overrides``."""
    run_dir = scratch / "runs" / name
    common = [
        f"optim.steps={steps}",
        f"log_every={LOG_EVERY}",
        "evaluate=false",
        "eval_every=0",
        "progress=false",
        "logger=none",
        "resume=false",
        f"checkpoint_every={steps}",
        f"data.cache_root={scratch / 'cache' / tree.name}",
        f"run_dir={run_dir}",
    ]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    env.pop("OMP_NUM_THREADS", None)
    done = subprocess.run(
        [sys.executable, "-m", "rl_prior.train", *common, *overrides], cwd=tree, env=env, capture_output=True, text=True
    )
    if done.returncode:
        raise RuntimeError(f"{name} failed:\n{done.stderr[-3000:]}")
    history = torch.load(run_dir / "checkpoint.pt", weights_only=False)["history"]
    rates = [row["actors_per_s"] / 64 for row in history[1:]]  # the blocks' nominal 64-actor steps
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ref-tree", type=Path, help="an older checkout (e.g. 4db2d5f) to time beside this tree")
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--scenarios", type=int, default=20)
    parser.add_argument("--source", nargs="+", default=["uncalibrated"], help="data/sumo=<name> of this tree")
    args = parser.parse_args()
    data = [f"data.num_scenarios={args.scenarios}", "data.workers=2"]
    configs: dict[str, tuple[Path, list[str]]] = {}
    if args.ref_tree is not None:
        configs[f"{args.ref_tree.name}, 1 process x 2 threads"] = (args.ref_tree.resolve(), [*data, "threads=2"])
    for source in args.source:
        mine = [*data, f"data/sumo={source}"]
        configs[f"this tree ({source}), 1 process x 2 threads"] = (REPO, [*mine, "threads=2", "processes=1"])
        configs[f"this tree ({source}), 2 processes x 1 thread"] = (REPO, [*mine, "threads=0", "processes=2"])
    rates: dict[str, list[float]] = {name: [] for name in configs}
    loads = []
    with tempfile.TemporaryDirectory(prefix="rl_prior_processes_") as tmp:
        scratch = Path(tmp)
        for i, (tree, overrides) in enumerate(configs.values()):  # the caches, outside the timings
            rate(tree, overrides, 2 * LOG_EVERY, scratch, f"warm{i}")
        for _ in range(args.rounds):
            for i, (name, (tree, overrides)) in enumerate(configs.items()):
                rates[name].append(rate(tree, overrides, args.steps, scratch, f"run{i}"))
                loads.append(os.getloadavg()[0])
    base = statistics.median(next(iter(rates.values())))
    print("| configuration | steps/s (median over rounds) | rounds | / first row |")
    print("| --- | ---: | --- | ---: |")
    for name, values in rates.items():
        median = statistics.median(values)
        print(f"| {name} | {median:.2f} | {' '.join(f'{v:.2f}' for v in values)} | {median / base:.2f} |")
    print(f"1-min load average {min(loads):.1f}-{max(loads):.1f}; {args.steps} steps, {args.scenarios} scenarios")


if __name__ == "__main__":
    main()
