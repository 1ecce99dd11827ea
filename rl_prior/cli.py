"""The ``rl-prior`` command: ``rl-prior <command> [args]``.

Commands are looked up in ``COMMANDS``; each takes the remaining arguments (Hydra overrides for the
config-driven ones).
"""

from __future__ import annotations

import sys
from collections.abc import Callable


def _demo(argv: list[str]) -> int:
    """The estimator study on the closed-form toy: variance and bias of every REINFORCE option."""
    import argparse

    from rl_prior.studies.estimator_toy import variance_study

    parser = argparse.ArgumentParser(prog="rl-prior demo", description=_demo.__doc__)
    parser.add_argument("--replicates", type=int, default=1000)
    parser.add_argument("--reward", choices=["halfplane", "box"], default="halfplane")
    args = parser.parse_args(argv)
    print(variance_study(args.reward, replicates=args.replicates))
    return 0


def _train(argv: list[str]) -> int:
    """Train a predictor from the Hydra config (``configs/``), e.g. ``rl-prior train experiment=mtp_only``."""
    from rl_prior.train import main

    return main(argv)


def _evaluate(argv: list[str]) -> int:
    """Forecasting metrics of trained runs on their held-out scenarios (the paper's Table 1 layout)."""
    from rl_prior.evaluate import main

    return main(argv)


def _drive(argv: list[str]) -> int:
    """Closed-loop episodes: the planner drives the SDV in SUMO on each run's forecasts, the others react."""
    from rl_prior.drive import main

    return main(argv)


def _build_cache(argv: list[str]) -> int:
    """Build (or reuse) the per-actor sample cache of a scenario source."""
    from rl_prior.data.cli import main

    return main(["build-cache", *argv])


COMMANDS: dict[str, Callable[[list[str]], int]] = {
    "train": _train,
    "evaluate": _evaluate,
    "drive": _drive,
    "build-cache": _build_cache,
    "demo": _demo,
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        names = ", ".join(COMMANDS)
        print(f"usage: rl-prior {{{names}}} [args]\n")
        for name, fn in COMMANDS.items():
            print(f"  {name:12s} {(fn.__doc__ or '').strip().splitlines()[0]}")
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    return COMMANDS[argv[0]](argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())
