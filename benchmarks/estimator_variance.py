"""Gradient variance and bias of every REINFORCE option against the closed-form gradient.

The toy of ``rl_prior.studies.estimator_toy`` at the paper's sizes (K = 16 modes, T = 11 waypoints, an indicator
reward per waypoint) with S = 50 samples per actor (48 for Rao-Blackwell, which needs a multiple of K).
Variance is the trace of the covariance of one estimate over independent replicates; the ratio is against
plain trajectory-level REINFORCE with no baseline, measured in the same run. Bias is the z-score of the mean
estimate projected on the exact gradient's direction (|z| < 3: no detectable bias).

Run: ``python benchmarks/estimator_variance.py`` (``--replicates``, ``--reward box``).
"""

from __future__ import annotations

import argparse

import torch

from rl_prior.studies.estimator_toy import variance_study


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reward", choices=["halfplane", "box"], default="halfplane")
    parser.add_argument("--modes", type=int, default=16)
    parser.add_argument("--waypoints", type=int, default=11)
    parser.add_argument("--samples", type=int, default=50)
    parser.add_argument("--replicates", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(variance_study(args.reward, args.modes, args.waypoints, args.samples, args.replicates, args.seed))


if __name__ == "__main__":
    main()
