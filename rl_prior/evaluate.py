"""Evaluation: forecasting metrics of trained policies on the held-out scenarios, as the paper's Table 1.

``rl-prior evaluate RUN_DIR [RUN_DIR ...] [--out DIR]`` loads each run's checkpoint, rebuilds its data split
from the config stored with it (the sample cache is reused), draws 50 smooth samples per actor and prints one
row per run, then the baselines' rows (``rl_prior.baselines``, on the first run's held-out split); the table
is also written as Markdown and CSV.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torch import Tensor

from rl_prior import keys
from rl_prior.baselines import evaluate_baselines, fallback_note
from rl_prior.distributions import TrajectoryMixture
from rl_prior.grid import RasterGrid
from rl_prior.metrics import ForecastMetrics, format_table, write_table

AV2_CREDIT = "Argoverse 2 data (c) 2022 Argo AI, LLC, CC BY-NC-SA 4.0"


@torch.no_grad()
def evaluate_policy(
    policy: torch.nn.Module,
    samples: TensorDictBase,
    index: Tensor,
    scene_of: Tensor,
    grid: RasterGrid,
    num_samples: int = 50,
    batch_size: int = 64,
    device: torch.device | str = "cpu",
    seed: int = 0,
    figures: int = 0,
    figure_dir: str | Path | None = None,
    credit: str | None = None,
) -> dict:
    """Metrics of ``policy`` on ``samples[index]``, batched by whole scenes, with a fixed sampling seed; with
    ``figures > 0`` also that many forecast figures (moving actors of the first batch) in ``figure_dir``."""
    from rl_prior.actions import MOVING_ACTIONS
    from rl_prior.metrics import plot_batch_actor
    from rl_prior.training.batching import SceneBatchSampler

    was_training = policy.training
    policy.eval()
    metrics = ForecastMetrics(grid)
    generator = torch.Generator(device=device).manual_seed(seed)
    for local in SceneBatchSampler(scene_of[index], batch_size, seed).epoch_batches(0):
        batch = policy(samples[index[local]].to(device))
        dist = TrajectoryMixture(*(batch.get(k) for k in keys.MIXTURE_PARAMS))
        samples_ = dist.sample_smooth((num_samples,), generator=generator)
        metrics.update(samples_, dist, batch)
        if figures > 0 and figure_dir is not None:
            moving = torch.isin(batch.get(keys.ACTION_LABEL), torch.tensor([int(a) for a in MOVING_ACTIONS]))
            for i in torch.nonzero(moving).squeeze(-1)[:figures].tolist():
                plot_batch_actor(batch, samples_, i, grid, Path(figure_dir) / f"forecast_{i:03d}.png", credit=credit)
            figures = 0
    policy.train(was_training)
    return metrics.compute()


def load_run(run_dir: str | Path, device: torch.device | str = "cpu"):
    """``(policy, config, data)`` of a finished or interrupted run."""
    from omegaconf import OmegaConf

    from rl_prior.config import TrainConfig
    from rl_prior.training.build import build_data, build_objective
    from rl_prior.training.checkpoint import load_checkpoint
    from rl_prior.training.loop import CHECKPOINT

    path = Path(run_dir) / CHECKPOINT
    state = load_checkpoint(path)
    if state is None:
        raise FileNotFoundError(f"{path}: no checkpoint (train first: rl-prior train run_dir={run_dir})")
    cfg: TrainConfig = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrainConfig), state["config"]))
    data = build_data(cfg, progress=False)
    objective, critic = build_objective(cfg, data.samples[data.val_index[:2]], data.grid)
    policy = objective.policy
    model = torch.nn.ModuleDict({"policy": policy, **({"critic": critic} if critic is not None else {})})
    model.load_state_dict(state["model"])
    return policy.to(device), cfg, data


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rl-prior evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run directories (with checkpoint.pt)")
    parser.add_argument("--out", default=None, help="where to write forecasting.md/.csv (default: the first run)")
    parser.add_argument("--samples", type=int, default=50)
    parser.add_argument("--figures", type=int, default=4, help="forecast figures per run (run_dir/figures)")
    args = parser.parse_args(argv)
    rows, sources, baselines = {}, set(), {}
    for run in args.runs:
        policy, cfg, data = load_run(run)
        sources.add(cfg.data.source)
        credit = AV2_CREDIT if cfg.data.source.startswith("av2") else None
        rows[cfg.experiment] = evaluate_policy(
            policy,
            data.samples,
            data.val_index,
            data.scene_of,
            data.grid,
            args.samples,
            cfg.data.batch_size,
            figures=args.figures,
            figure_dir=Path(run) / "figures",
            credit=credit,
        )
        (Path(run) / "metrics.json").write_text(json.dumps(rows[cfg.experiment], indent=1))
        baselines = baselines or evaluate_baselines(data.samples, data.val_index, data.grid)  # the first run's split
    rows.update(baselines)
    print(format_table(rows) + fallback_note(baselines))
    if any(source.startswith("av2") for source in sources):
        print(AV2_CREDIT)  # the data licence asks derived tables to carry it
    out = Path(args.out or args.runs[0])
    md, csv = write_table(rows, out / "forecasting")
    print(f"wrote {md} and {csv}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
