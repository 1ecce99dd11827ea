"""Experiment (issue 11, item 3): a separate weight on the prior's gradient through the mode logits.

Trains the default row with the REINFORCE term seeing ``w * logits + (1 - w) * logits.detach()`` (same value,
its logit gradient scaled by ``w``; ``w = 0`` detaches the prior from the mode weights, ``w = 1`` is the
default); the MTP loss is unchanged. Opt-in, for this experiment only: the objective itself is not changed
(the training's ``build_objective`` is wrapped in this process). Prints the run's metrics table.

Run (repo root): ``python benchmarks/prior_logit_weight.py --weight 0``
"""

from __future__ import annotations

import argparse

import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDictBase

import rl_prior.training.loop as loop
from rl_prior import keys
from rl_prior.metrics import POINT_COLUMNS, TABLE1_COLUMNS, format_table
from rl_prior.train import CONFIG_DIR, to_train_config


class _ScaledLogits(torch.nn.Module):
    """Wraps the prior loss: its input logits carry a gradient scaled by ``weight``."""

    def __init__(self, prior: torch.nn.Module, weight: float) -> None:
        super().__init__()
        self.prior, self.weight = prior, weight

    def forward(self, td: TensorDictBase):
        logits = td.get(keys.LOGITS)
        td = td.copy()
        td.set(keys.LOGITS, self.weight * logits + (1.0 - self.weight) * logits.detach())
        return self.prior(td)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weight", type=float, default=0.0)
    parser.add_argument("overrides", nargs="*", help="further training overrides")
    args = parser.parse_args()
    build = loop.build_objective

    def build_scaled(*a, **k):
        objective, critic = build(*a, **k)
        i = list(objective.losses).index(objective.prior)
        objective.losses[i] = _ScaledLogits(objective.prior, args.weight)
        return objective, critic

    loop.build_objective = build_scaled
    run_dir = f"runs/reinforce_logit_weight_{args.weight:g}"
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = to_train_config(compose("train", overrides=[f"run_dir={run_dir}", "progress=false", *args.overrides]))
    result = loop.train(cfg)
    print(f"prior logit-gradient weight {args.weight:g} ({run_dir})")
    print(format_table({f"logit weight {args.weight:g}": result.metrics}, TABLE1_COLUMNS + POINT_COLUMNS))


if __name__ == "__main__":
    main()
