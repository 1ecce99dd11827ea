"""The main job's real training step (default model and config, 2 SUMO scenarios) in steps/s, quiet and while
one other process keeps a core busy, for 1 and 2 torch threads under OpenMP's default wait policy and under
``OMP_WAIT_POLICY=PASSIVE`` (what ``import rl_prior`` sets): the measurement behind ``threads=0`` (auto) and
the wait policy (``rl_prior.training.threads``; issue 20, row 7).

Each configuration runs in its own process, since OpenMP reads its wait policy when torch loads it (torch is
imported first there, so ``rl_prior`` leaves the policy as the environment has it). The burner is
``python -c 'while True: pass'``, unpinned. A rate is the median over the run's 5-step logging blocks (the
first dropped); rounds interleave every configuration.

    python benchmarks/threads_under_load.py [--steps 60] [--rounds 2]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

CHILD = """
import json, sys
import torch  # first, so that rl_prior leaves OMP_WAIT_POLICY as the environment has it
from hydra import compose, initialize_config_dir
from rl_prior.train import CONFIG_DIR, to_train_config
from rl_prior.training.loop import train
threads, steps, scratch = sys.argv[1:4]
overrides = [
    "data.num_scenarios=2", "data.workers=1", f"optim.steps={steps}", "log_every=5", "evaluate=false",
    "eval_every=0", "progress=false", "logger=none", f"data.cache_root={scratch}/cache", f"run_dir={scratch}/run",
    "resume=false", f"threads={threads}", "checkpoint_every=100000",
]
with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
    cfg = to_train_config(compose("train", overrides=overrides))
history = train(cfg).history
rates = [row["actors_per_s"] / cfg.data.batch_size for row in history[1:]]
print(json.dumps(sorted(rates)[len(rates) // 2]))
"""
POLICIES = ("default", "PASSIVE")
THREADS = ("1", "2")


def rate(policy: str, threads: str, steps: int, scratch: str) -> float:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS")}
    if policy != "default":
        env["OMP_WAIT_POLICY"] = policy
    cmd = [sys.executable, "-c", CHILD, threads, str(steps), scratch]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"{policy} / {threads} threads failed:\n{out.stderr[-3000:]}")
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    rates: dict[tuple[str, str, str], list[float]] = {}
    loads = {"quiet": [], "burner": []}
    with tempfile.TemporaryDirectory(prefix="rl_prior_threads_") as scratch:
        rate("PASSIVE", "1", 10, scratch)  # builds the samples once, outside the timings
        for _ in range(args.rounds):
            for load in ("quiet", "burner"):
                burner = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if load == "burner" else None
                try:
                    for policy in POLICIES:
                        for threads in THREADS:
                            rates.setdefault((policy, threads, load), []).append(
                                rate(policy, threads, args.steps, scratch)
                            )
                            loads[load].append(os.getloadavg()[0])
                finally:
                    if burner is not None:
                        burner.kill()
                        burner.wait()
    base = statistics.median(rates[("default", "2", "quiet")])
    print("| OMP_WAIT_POLICY | threads | quiet steps/s | burner steps/s | burner / quiet time | quiet / old default |")
    print("| --- | --- | ---: | ---: | ---: | ---: |")
    for policy in POLICIES:
        for threads in THREADS:
            quiet, burnt = (statistics.median(rates[(policy, threads, k)]) for k in ("quiet", "burner"))
            print(f"| {policy} | {threads} | {quiet:.2f} | {burnt:.2f} | {quiet / burnt:.2f} | {quiet / base:.2f} |")
    print(
        f"1-min load average: quiet {min(loads['quiet']):.1f}-{max(loads['quiet']):.1f}, "
        f"burner {min(loads['burner']):.1f}-{max(loads['burner']):.1f}; rounds {args.rounds}, steps {args.steps}"
    )
    print(json.dumps({f"{p}/{t}/{k}": v for (p, t, k), v in rates.items()}))


if __name__ == "__main__":
    main()
