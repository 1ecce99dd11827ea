"""The paper's ablation (Tables 3/4) on the simulator data: one training run per row, then the metrics table.

Each row is ``configs/experiment/<row>.yaml`` trained with the same seed, data and budget (``--steps``,
``--scenarios``) and evaluated on the same held-out scenarios with 50 smooth samples per actor. Runs go to
``runs/ablation/<row>`` (resumed if present); the table is printed and written to
``runs/ablation/ablation.md|.csv``. Run: ``python benchmarks/ablation.py`` (about 4 minutes per row on 2 CPU
cores at the defaults).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from hydra import compose, initialize_config_dir

from rl_prior.metrics import format_table, write_table
from rl_prior.train import CONFIG_DIR, to_train_config
from rl_prior.training.loop import train

ROWS = (
    "mtp_only",
    "reconstruction",
    "centerline_mean",
    "reachable_mean",
    "centerline_reparam",
    "reachable_reparam",
    "reinforce_reach",
    "reinforce_reach_route",
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", nargs="*", default=list(ROWS))
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--scenarios", type=int, default=48)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/ablation")
    args = parser.parse_args()
    results = {}
    for row in args.rows:
        overrides = [
            f"experiment={row}",
            f"optim.steps={args.steps}",
            f"data.num_scenarios={args.scenarios}",
            f"seed={args.seed}",
            f"run_dir={args.out}/{row}",
            "progress=false",
        ]
        with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
            cfg = to_train_config(compose("train", overrides=overrides))
        metrics_path = Path(cfg.run_dir) / "metrics.json"
        result = train(cfg)
        results[row] = result.metrics if result.metrics is not None else json.loads(metrics_path.read_text())
        print(f"{row}: done", flush=True)
    print(
        f"steps={args.steps} scenarios={args.scenarios} seed={args.seed} (simulator data, held-out scenarios, "
        "50 smooth samples per actor)"
    )
    print(format_table(results))
    md, csv = write_table(results, Path(args.out) / "ablation")
    print(f"wrote {md} and {csv}")


if __name__ == "__main__":
    main()
