"""How the REINFORCE prior enters the default objective: the issue's diagnoses 1 and 2, measured on trained runs.

For each run (default: the main job's ``runs/reinforce_reach_route`` and ``runs/mtp_only``), on its held-out
actors (moving, with a logged future), with the *default* objective (``beta L_symmetric + gamma L_prior``,
``rl_prior.config`` defaults) evaluated at the run's trained parameters:

1. per actor, the gradient norms of the two terms with respect to the mixture's parameters: the ratio
   prior / MTP on the mode logits (the MTP term's logit gradient is its cross-entropy's), and MTP / prior on
   the means and on the scale factors; the median and quartiles over actors. Also the mean weight of the
   closest mode ``p(a^{k_hat} | x)`` (the MTP loss's target mode).
2. for the actors whose logged 5 s waypoint is 40-80 m ahead (x in the actor frame), the mean weight of the
   modes whose 5 s mean is more than 10 m short of it (``mu^k_{T-1,x} < y^gt_{T-1,x} - 10``), and the share of
   the prior's samples whose 5 s waypoint lies off the raster (where the reward is 0).

Run (repo root): ``python benchmarks/prior_diagnosis.py`` (after ``python benchmarks/baselines.py --train``).
"""

from __future__ import annotations

import argparse

import torch

from rl_prior import keys
from rl_prior.actions import MOVING_ACTIONS
from rl_prior.config import TrainConfig
from rl_prior.data.batching import SceneBatchSampler
from rl_prior.distributions import TrajectoryMixture
from rl_prior.evaluate import load_run
from rl_prior.objectives.mtp import closest_mode
from rl_prior.training.build import build_objective


def _quartiles(x: torch.Tensor) -> str:
    q = torch.quantile(x.double(), torch.tensor([0.25, 0.5, 0.75], dtype=torch.float64))
    return f"{q[1]:.2f} [{q[0]:.2f}, {q[2]:.2f}]"


def diagnose(run: str, max_batches: int, seed: int = 0) -> dict[str, str]:
    policy, cfg, data = load_run(run)
    policy.eval()
    default = TrainConfig()  # the default objective (reinforce, reach + route, gamma = beta = 0.1)
    default.data, default.model = cfg.data, cfg.model
    objective = build_objective(default, data.samples[data.val_index[:2]], data.grid)
    mtp, prior = objective.mtp, objective.prior
    torch.manual_seed(seed)
    stats: dict[str, list[torch.Tensor]] = {k: [] for k in ("logits", "loc", "scale", "w_closest", "w_slow", "off")}
    moving_codes = torch.tensor([int(a) for a in MOVING_ACTIONS])
    sampler = SceneBatchSampler(data.scene_of[data.val_index], cfg.data.batch_size, seed)
    for n, local in enumerate(sampler.epoch_batches(0)):
        if n >= max_batches:
            break
        batch = data.samples[data.val_index[local]]
        with torch.no_grad():
            out = policy(batch)
        params = [out.get(k).detach().requires_grad_(True) for k in keys.MIXTURE_PARAMS]
        for k, p in zip(keys.MIXTURE_PARAMS, params, strict=True):
            out.set(k, p)
        g_mtp = torch.autograd.grad(mtp(out)["loss_symmetric"], params)
        g_prior = torch.autograd.grad(prior(out)["loss_prior"], params)
        valid = batch.get(keys.FUTURE_VALID)
        keep = torch.isin(batch.get(keys.ACTION_LABEL), moving_codes) & valid.any(-1)

        def norm(g: torch.Tensor, keep: torch.Tensor = keep) -> torch.Tensor:
            return g.flatten(1).norm(dim=1)[keep]  # per actor

        stats["logits"].append(norm(g_prior[0]) / norm(g_mtp[0]).clamp_min(1e-12))
        stats["loc"].append(norm(g_mtp[1]) / norm(g_prior[1]).clamp_min(1e-12))
        stats["scale"].append(norm(g_mtp[2]) / norm(g_prior[2]).clamp_min(1e-12))
        dist = TrajectoryMixture(*(p.detach() for p in params))
        future = batch.get(keys.FUTURE)
        k_hat = closest_mode(dist.loc, future, valid)
        w = dist.mode_probs
        stats["w_closest"].append(w.gather(-1, k_hat[:, None])[:, 0][keep])
        gt_x = future[:, -1, 0]
        far = keep & valid[:, -1] & (gt_x >= 40) & (gt_x <= 80)
        slow = dist.loc[:, :, -1, 0] < gt_x[:, None] - 10.0
        stats["w_slow"].append((w * slow).sum(-1)[far])
        s = dist.sample((48,))[:, far, -1]  # [S, n_far, 2]
        g = data.grid
        off = (s[..., 0] < g.x_min) | (s[..., 0] >= g.x_max) | (s[..., 1] < g.y_min) | (s[..., 1] >= g.y_max)
        stats["off"].append(off.float().mean(0))
    cat = {k: torch.cat(v) for k, v in stats.items()}
    return {
        "actors": str(len(cat["logits"])),
        "logits: prior/MTP": _quartiles(cat["logits"]),
        "means: MTP/prior": _quartiles(cat["loc"]),
        "scales: MTP/prior": _quartiles(cat["scale"]),
        "weight of the closest mode": f"{cat['w_closest'].mean():.3f}",
        "actors 40-80 m": str(len(cat["w_slow"])),
        "weight of modes >10 m slow": f"{cat['w_slow'].mean():.3f}" if len(cat["w_slow"]) else "-",
        "samples off the raster at 5 s": f"{cat['off'].mean():.3f}" if len(cat["off"]) else "-",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="*", default=["runs/reinforce_reach_route", "runs/mtp_only"])
    parser.add_argument("--batches", type=int, default=1000, help="held-out batches at most (default: all)")
    args = parser.parse_args()
    torch.set_num_threads(2)
    rows = {run: diagnose(run, args.batches) for run in args.runs}
    names = list(next(iter(rows.values())))
    print("| figure (median [quartiles] over held-out moving actors) | " + " | ".join(rows) + " |")
    print("| --- |" + " ---: |" * len(rows))
    for name in names:
        print(f"| {name} | " + " | ".join(r[name] for r in rows.values()) + " |")


if __name__ == "__main__":
    main()
