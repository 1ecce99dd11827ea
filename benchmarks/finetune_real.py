"""What a few real scenes add to a simulator-trained forecaster: leave-one-scene-out over the shared real AV2
forecasting scenes (issue 18 part 5).

For each real scene with samples (a logged future; the test split's scene has none and is listed as skipped), a
fine-tune starts from the simulator run's weights (``init_from``, optimiser fresh) and trains ``--steps`` on the
other real scenes, and the same recipe runs from scratch ("real only"); these, the simulator run alone and constant
velocity are then scored on the held-out scene, on the same actors (``rl_prior.evaluate.load_run`` with the held-out
scene as other data: every sample held out). Each fold's data are a folder of links to its scenes (``<out>/roots/``,
the shared data untouched). The table gives per fold the moving actors and meanADE / minADE / FLE (all moving
actors), then the mean over folds with its standard error. Fine-tunes resume from their checkpoints and finished
folds are read back (``<out>/folds.json``), so the script can be stopped and started again.

Run (repo root), after a simulator run, e.g. ``python -m rl_prior.train optim.steps=300 threads=1 data.workers=1
run_dir=runs/finetune_real/sumo``: ``python benchmarks/finetune_real.py --base runs/finetune_real/sumo`` (``--steps
150``, ``--lr 3e-4``; ``-- KEY=VALUE ...``: more training overrides, e.g. ``threads=1``). About a minute for the two
folds on one core.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from collections.abc import Sequence
from pathlib import Path

from hydra import compose, initialize_config_dir

from rl_prior.baselines import evaluate_baselines
from rl_prior.evaluate import load_run
from rl_prior.metrics.evaluation import evaluate_policy
from rl_prior.metrics.figure import AV2_CREDIT
from rl_prior.paths import av2_root
from rl_prior.train import CONFIG_DIR, to_train_config
from rl_prior.training.checkpoint import CHECKPOINT, load_checkpoint
from rl_prior.training.loop import train

METRICS = (("meanADE m", "mean_ade/all", 1.0), ("minADE m", "min_ade/all", 1.0), ("FLE %", "fle/all", 100.0))
ROWS = ("sumo only", "fine-tuned", "real only", "constant_velocity")


def real_scenes(root: Path) -> list[Path]:
    """The scenario folders of the shared AV2 forecasting samples (``<root>/forecasting/<id>/``)."""
    folder = root / "forecasting"
    scenes = sorted(p for p in folder.iterdir() if p.is_dir()) if folder.is_dir() else []
    if not scenes:
        raise FileNotFoundError(f"no AV2 forecasting scenes under {folder} (set RL_PRIOR_DATA_ROOT)")
    return scenes


def linked_root(where: Path, scenes: Sequence[Path]) -> Path:
    """``where/<id>/`` holding links to each scene's files: a data root of exactly these scenes."""
    for scene in scenes:
        folder = where / scene.name
        folder.mkdir(parents=True, exist_ok=True)
        for file in scene.iterdir():
            link = folder / file.name
            if not link.is_symlink():
                link.symlink_to(file.resolve())
    return where


def score(run: Path, root: Path, baselines: bool) -> dict[str, dict]:
    """``run`` on every sample of the scenes under ``root``, with its own seed; constant velocity beside."""
    policy, cfg, data = load_run(run, data={"source": "av2_forecasting", "root": str(root)})
    metrics = evaluate_policy(
        policy,
        data.samples,
        data.val_index,
        data.scene_of,
        data.grid,
        cfg.eval_samples,
        cfg.data.batch_size,
        seed=cfg.seed,
    )
    rows = {"run": metrics}
    if baselines:
        rows["constant_velocity"] = evaluate_baselines(data.samples, data.val_index, data.grid)["constant_velocity"]
    return rows


def fold(
    base: Path, scene: Path, others: Sequence[Path], out: Path, steps: int, lr: float, extra: Sequence[str]
) -> dict:
    """One fold: fine-tune ``base`` on ``others``, and the same recipe from scratch; each, ``base`` alone and
    constant velocity scored on ``scene``, on the same actors."""
    held = linked_root(out / "roots" / f"only-{scene.name}", [scene])
    train_root = linked_root(out / "roots" / f"without-{scene.name}", others)
    common = [
        "data.source=av2_forecasting",
        f"data.root={train_root}",
        f"data.cache_root={out / 'cache'}",
        "data.val_fraction=0",  # every sample of the other scenes trains; the held-out scene is scored apart
        f"optim.steps={steps}",
        f"optim.lr={lr}",
        "optim.warmup_steps=10",
        "evaluate=false",
        "eval_every=0",
        "progress=false",
        f"experiment={load_checkpoint(base / CHECKPOINT)['config']['experiment']}",
        *extra,
    ]
    rows = {"sumo only": score(base, held, baselines=False)["run"]}  # first: a scene without samples is refused
    for row, start, name in (("fine-tuned", [f"init_from={base}"], "fold"), ("real only", [], "scratch")):
        run = out / f"{name}-{scene.name}"
        with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
            cfg = to_train_config(compose("train", overrides=[*common, *start, f"run_dir={run}"]))
        train(cfg)
        scored = score(run, held, baselines=True)
        rows[row], rows["constant_velocity"] = scored["run"], scored["constant_velocity"]
    actors = {int(r["count/mean_ade/all"]) for r in rows.values()}
    assert len(actors) == 1, f"{scene.name}: rows scored on different actors ({actors})"
    return {
        "scene": scene.name,
        "actors": actors.pop(),
        "trained_on": sorted(load_checkpoint(run / CHECKPOINT)["data"]["train"]),  # the scenes with samples
        "rows": rows,
    }


def table(folds: Sequence[dict]) -> str:
    """Per fold and row the ``METRICS``, then their mean and standard error over folds."""
    head = "| held-out scene | moving actors | row | " + " | ".join(m[0] for m in METRICS) + " |"
    lines = [head, "| --- | ---: | --- |" + " ---: |" * len(METRICS)]
    for f in folds:
        for row in ROWS:
            cells = [f"{f['rows'][row][key] * scale:.2f}" for _, key, scale in METRICS]
            lines.append(f"| {f['scene'][:8]} | {f['actors']} | {row} | " + " | ".join(cells) + " |")
    for row in ROWS:
        cells = []
        for _, key, scale in METRICS:
            values = [f["rows"][row][key] * scale for f in folds]
            se = statistics.stdev(values) / math.sqrt(len(values)) if len(values) > 1 else float("nan")
            cells.append(f"{statistics.mean(values):.2f} ± {se:.2f}")
        lines.append(
            f"| mean ± s.e. ({len(folds)} folds) | {sum(f['actors'] for f in folds)} | {row} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", type=Path, required=True, help="the simulator-trained run directory")
    parser.add_argument("--out", type=Path, default=Path("runs/finetune_real"))
    parser.add_argument("--steps", type=int, default=150, help="fine-tuning steps per fold")
    parser.add_argument("--lr", type=float, default=3e-4, help="fine-tuning learning rate (cosine, 10 warm-up)")
    parser.add_argument("--data-root", type=Path, default=None, help="AV2 samples (default: rl_prior.paths.av2_root)")
    parser.add_argument("overrides", nargs="*", help="more training overrides, after --")
    args = parser.parse_args(argv)
    scenes = real_scenes(args.data_root or av2_root())
    done_path = args.out / "folds.json"
    done = json.loads(done_path.read_text()) if done_path.exists() else {}
    key = f"steps={args.steps} lr={args.lr} base={args.base} rows={len(ROWS)}"
    folds = []
    for scene in scenes:
        others = [s for s in scenes if s != scene]
        cached = done.get(key, {}).get(scene.name)
        if cached is None:
            try:
                cached = fold(args.base, scene, others, args.out, args.steps, args.lr, args.overrides)
            except ValueError as err:  # a scene without samples (no logged future) cannot be scored
                print(f"skipped {scene.name}: {str(err).splitlines()[0][:300]}")
                continue
            done.setdefault(key, {})[scene.name] = cached
            args.out.mkdir(parents=True, exist_ok=True)
            done_path.write_text(json.dumps(done, indent=1, default=str))
        folds.append(cached)
    print(f"leave-one-scene-out, {key}: fine-tuned from the simulator run on the other real scenes")
    print(table(folds))
    print(AV2_CREDIT)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
