"""The real-data table (issue 18 part 4): simulator-trained runs scored on every real scene, beside the baselines.

Each finished run under ``--runs LABEL=DIR`` (``DIR/<row>/seed<S>``, as ``benchmarks/ablation.py`` writes them)
is scored on every real source (Argoverse 2 forecasting scenarios, Argoverse 2 sensor logs, the Waymo Open Motion
scenario), every sample held out, exactly as ``rl-prior evaluate RUN --data source=... root=...`` does it (the run's
own model and sample config, 50 smooth samples, the run's evaluation seed, batches of whole scenes), and the
constant-velocity and lane-following baselines on the same actors. Per actor it keeps meanADE, minADE, pointADE
(the most likely mode's mean: a point forecast, as the baselines are), that point forecast's signed along-track
error at 5 s (+: ahead of the truth; where the forecast's centre is off) and the final lane error
(``rl_prior.metrics.forecasting.per_actor_metrics``), written to ``<run>/real-<source>.npz`` (read back on a rerun:
the script resumes; a file missing a field, or scored from another sample cache than the run's on that
source now (the data or their reader changed), is scored again), and checks that their means equal
``evaluate_policy``'s.

The table, per source and over all real sources pooled, per action (straight / left / right, the moving actors
with a logged future): the actor count ``n``; for each trained row the mean over seeds of the per-seed means, +-
the standard error over seeds (training variation), and in brackets the standard error over actors (the scenes'
variation: few actors, wide brackets); for the baselines, deterministic, the mean +- the standard error over
actors; and each trained row's meanADE against constant velocity's on the same actors (ratio of means per seed,
mean +- s.e. over seeds). A cell with fewer than ``--min-actors`` actors prints its count only: the real scenes
hold a few hundred moving actors, nearly all straight, and a mean over five actors carries no claim.

Run (repo root), after ``benchmarks/ablation.py`` trained the rows: ``python benchmarks/real_table.py --runs
calibrated=runs/ablation-calibrated uncalibrated=runs/ablation`` (``--rows``, ``--seeds``; ``--markdown FILE``
also writes the table). About a minute per run on one core.
"""

from __future__ import annotations

import argparse
import math
import statistics
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from rl_prior import keys
from rl_prior.actions import MOVING_ACTIONS
from rl_prior.baselines import BASELINES
from rl_prior.data.batching import SceneBatchSampler
from rl_prior.distributions import TrajectoryMixture
from rl_prior.evaluate import load_run
from rl_prior.metrics.evaluation import evaluate_policy
from rl_prior.metrics.forecasting import NUM_EVAL_SAMPLES, evaluation_samples, per_actor_metrics
from rl_prior.paths import av2_root, womd_root

SOURCES: dict[str, Callable[[], Path]] = {  # source -> its data root (the shared real data by default)
    "av2_forecasting": av2_root,
    "av2_sensor": av2_root,
    "womd": womd_root,
}
FIELDS = ("action", "has_future", "mean_ade", "min_ade", "point_ade", "along_5s", "final_defined", "fle", "fle_defined")
METRICS = (
    ("meanADE m", "mean_ade", 1.0),
    ("FLE %", "fle", 100.0),
    ("minADE m", "min_ade", 1.0),
    ("pointADE m", "point_ade", 1.0),  # the most likely mode's mean: a point forecast beside the baselines'
    ("along 5 s m", "along_5s", 1.0),  # the point forecast's signed along-track error at 5 s (+: too far ahead)
)
BASELINE_ROWS = tuple(BASELINES)
DEFINED_BY = {"fle": "fle_defined", "along_5s": "final_defined"}  # metrics defined only where this flag is set


@dataclass(frozen=True)
class Actors:
    """Per-actor metrics of one forecaster on one source, aligned by sample index."""

    index: np.ndarray  # [N] sample indices
    values: dict[str, np.ndarray]  # FIELDS -> [N]

    def cell(self, metric: str, action: int) -> np.ndarray:
        """The metric's values over the moving actors of ``action`` that define it."""
        v = self.values
        mask = (v["action"] == action) & v["has_future"].astype(bool)
        if metric in DEFINED_BY:
            mask &= v[DEFINED_BY[metric]].astype(bool)
        return v[metric][mask]


def _save(path: Path, actors: Actors, cache: str) -> None:
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, index=actors.index, cache=np.array(cache), **actors.values)
    tmp.replace(path)  # atomic: an interrupted run leaves no half file


def _load(path: Path, cache: str) -> Actors | None:
    """The actors saved at ``path``; None when it is absent, lacks a field (written before the field was added)
    or was scored on other samples than the cache named ``cache`` (the data or their reader changed since:
    the cache's key names both), so the run is scored again."""
    if not path.exists():
        return None
    with np.load(path) as f:
        if not all(k in f.files for k in FIELDS) or "cache" not in f.files or str(f["cache"]) != cache:
            return None
        return Actors(f["index"], {k: f[k] for k in FIELDS})


def _collect(rows: list[tuple[torch.Tensor, object]]) -> Actors:
    index = torch.cat([i for i, _ in rows]).numpy()
    values = {k: torch.cat([a[k] for _, a in rows]).numpy() for k in FIELDS}
    return Actors(index, values)


def _with_along(metrics: dict, point: torch.Tensor, batch: object) -> dict:
    """``metrics`` plus ``along_5s``: the point forecast's last waypoint minus the truth's along the actor's
    heading (the actor frame's x), where the last waypoint is logged: + ahead of the truth, - behind it."""
    along = (point[:, -1, 0] - batch.get(keys.FUTURE)[:, -1, 0]) * metrics["final_defined"]
    return {**metrics, "along_5s": along}


def score_run(run: Path, source: str, loaded: tuple) -> tuple[Actors, dict[str, Actors]]:
    """Per-actor metrics of ``run`` (``loaded``: its ``load_run`` on ``source``) and the baselines' on the same
    actors: the loop of ``evaluate_policy``, keeping the per-actor values; its means are checked against
    ``evaluate_policy``'s."""
    policy, cfg, data = loaded
    policy.eval()
    index = data.val_index
    generator = torch.Generator().manual_seed(cfg.seed)
    rows, baseline_rows = [], {name: [] for name in BASELINE_ROWS}
    with torch.no_grad():
        for local in SceneBatchSampler(data.scene_of[index], cfg.data.batch_size, cfg.seed).epoch_batches(0):
            chunk = index[local]
            batch = policy(data.samples[chunk])
            dist = TrajectoryMixture(*(batch.get(k) for k in keys.MIXTURE_PARAMS))
            samples = evaluation_samples(dist, NUM_EVAL_SAMPLES, generator=generator)
            rows.append((chunk, _with_along(per_actor_metrics(samples, dist, batch, data.grid, route=False),
                                            dist.deterministic_sample, batch)))  # fmt: skip
            for name, forecast in BASELINES.items():
                path = forecast(batch)
                metrics = per_actor_metrics(path[None], None, batch, data.grid, False, path)
                baseline_rows[name].append((chunk, _with_along(metrics, path, batch)))
    actors = _collect(rows)
    reference = evaluate_policy(policy, data.samples, index, data.scene_of, data.grid, NUM_EVAL_SAMPLES,
                                cfg.data.batch_size, seed=cfg.seed)  # fmt: skip
    for metric in ("mean_ade", "min_ade"):
        mine = actors.values[metric][actors.values["has_future"].astype(bool)
                                     & np.isin(actors.values["action"], [int(a) for a in MOVING_ACTIONS])]  # fmt: skip
        if len(mine) and not math.isclose(float(mine.mean()), reference[f"{metric}/all"], rel_tol=1e-9):
            raise AssertionError(f"{run} on {source}: {metric} {mine.mean()} != evaluate_policy's {reference}")
    return actors, {name: _collect(r) for name, r in baseline_rows.items()}


def scored(run: Path, source: str, root: Path) -> tuple[Actors, dict[str, Actors]]:
    """``score_run``, read back from ``<run>/real-<source>.npz`` when a previous call wrote it from the same
    sample cache (the run is loaded to name it; that is cheap once the cache is built)."""
    loaded = load_run(run, data={"source": source, "root": str(root)})
    cache = Path(loaded[2].cache_path).name
    path = run / f"real-{source}.npz"
    paths = {name: run / f"real-{source}-{name}.npz" for name in BASELINE_ROWS}
    actors, baselines = _load(path, cache), {name: _load(p, cache) for name, p in paths.items()}
    if actors is not None and all(b is not None for b in baselines.values()):
        return actors, baselines
    actors, baselines = score_run(run, source, loaded)
    for name, a in baselines.items():
        _save(paths[name], a, cache)
    _save(path, actors, cache)
    return actors, baselines


def pooled(parts: Iterable[Actors]) -> Actors:
    """Several sources' actors as one set (sample indices are per source, kept only for alignment checks)."""
    parts = list(parts)
    return Actors(np.concatenate([p.index for p in parts]), {k: np.concatenate([p.values[k] for p in parts])
                                                             for k in FIELDS})  # fmt: skip


def _se(values: Sequence[float]) -> float:
    return statistics.stdev(values) / math.sqrt(len(values)) if len(values) > 1 else math.nan


def _mean_se(values: np.ndarray) -> tuple[float, float]:
    return float(values.mean()), (float(values.std(ddof=1) / math.sqrt(len(values))) if len(values) > 1 else math.nan)


def table(results: Mapping[str, Mapping[int, Actors]], baselines: Mapping[str, Actors], min_actors: int) -> list[str]:
    """Markdown lines: trained rows (seeds) then baselines, per action, each metric; see the module docstring."""
    header = ["row (seeds)"]
    for a in MOVING_ACTIONS:
        header += [f"n {a.label}"] + [f"{name} {a.label}" for name, _, _ in METRICS] + [f"meanADE / CV {a.label}"]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    cv = baselines["constant_velocity"]
    for row, seeds in results.items():
        cells = [f"{row} ({len(seeds)})"]
        for a in MOVING_ACTIONS:
            n = len(cv.cell("mean_ade", int(a)))
            cells.append(str(n))
            if n < min_actors or not seeds:
                cells += ["-"] * (len(METRICS) + 1)
                continue
            for _, metric, scale in METRICS:
                per_seed = [scale * float(s.cell(metric, int(a)).mean()) for s in seeds.values()
                            if len(s.cell(metric, int(a)))]  # fmt: skip
                actor_se = [scale * _mean_se(s.cell(metric, int(a)))[1] for s in seeds.values()
                            if len(s.cell(metric, int(a)))]  # fmt: skip
                if not per_seed:
                    cells.append("-")
                    continue
                se = _se(per_seed)
                spread = f" +- {se:.2f}" if not math.isnan(se) else ""
                cells.append(f"{statistics.mean(per_seed):.2f}{spread} [{statistics.mean(actor_se):.2f}]")
            ratio = [float(s.cell("mean_ade", int(a)).mean() / cv.cell("mean_ade", int(a)).mean())
                     for s in seeds.values()]  # fmt: skip
            se = _se(ratio)
            cells.append(f"{statistics.mean(ratio):.2f}" + (f" +- {se:.2f}" if not math.isnan(se) else ""))
        lines.append("| " + " | ".join(cells) + " |")
    for name, actors in baselines.items():
        cells = [name]
        for a in MOVING_ACTIONS:
            n = len(actors.cell("mean_ade", int(a)))
            cells.append(str(n))
            if n < min_actors:
                cells += ["-"] * (len(METRICS) + 1)
                continue
            for _, metric, scale in METRICS:
                values = actors.cell(metric, int(a))
                if metric in ("min_ade", "point_ade") or not len(values):
                    cells.append("=" if len(values) else "-")  # one forecast: minADE and pointADE are meanADE
                    continue
                mean, se = _mean_se(values)
                cells.append(f"{scale * mean:.2f} +- {scale * se:.2f}")
            ratio = actors.cell("mean_ade", int(a)).mean() / cv.cell("mean_ade", int(a)).mean()
            cells.append(f"{ratio:.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def parse_runs(pairs: Sequence[str]) -> dict[str, Path]:
    out = {}
    for pair in pairs:
        label, sep, folder = pair.partition("=")
        if not sep or not label or not folder:
            raise argparse.ArgumentTypeError(f"--runs: want LABEL=DIR, got {pair!r}")
        out[label] = Path(folder)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="+", required=True, help="LABEL=DIR: ablation outputs (DIR/<row>/seed<S>)")
    parser.add_argument("--rows", nargs="+", default=["reinforce_reach_route", "mtp_only"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--sources", nargs="+", default=list(SOURCES), choices=list(SOURCES))
    parser.add_argument("--min-actors", type=int, default=10, help="cells with fewer actors print their count only")
    parser.add_argument("--markdown", type=Path, help="also write the tables here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    roots = {source: SOURCES[source]() for source in args.sources}
    missing = [f"{s}: {r}" for s, r in roots.items() if not r.exists()]
    if missing:
        raise SystemExit(f"real data root(s) not found: {'; '.join(missing)} (set RL_PRIOR_DATA_ROOT / _WOMD_ROOT)")
    results: dict[str, dict[str, dict[int, Actors]]] = {s: {} for s in args.sources}
    baselines: dict[str, dict[str, Actors]] = {}
    skipped = []
    for label, folder in parse_runs(args.runs).items():
        for row in args.rows:
            for seed in args.seeds:
                run = folder / row / f"seed{seed}"
                if not (run / "metrics.json").exists():  # not trained to the end (yet)
                    skipped.append(str(run))
                    continue
                for source, root in roots.items():
                    actors, base = scored(run, source, root)
                    results[source].setdefault(f"{row}, {label}", {})[seed] = actors
                    baselines.setdefault(source, base)
                    print(f"{run} on {source}: {len(actors.index)} samples", flush=True)
    if skipped:
        print(f"not finished (skipped): {', '.join(skipped)}")
    text = []
    for source in [*args.sources, "all real"]:
        if source == "all real":
            rows = {r: {seed: pooled(results[s][r][seed] for s in args.sources) for seed in seeds}
                    for r, seeds in results[args.sources[0]].items()}  # fmt: skip
            base = {name: pooled(baselines[s][name] for s in args.sources) for name in BASELINE_ROWS}
        else:
            rows, base = results[source], baselines.get(source)
        if base is None:
            continue
        text += [f"\n{source}: mean +- s.e. over seeds [s.e. over actors]; n = moving actors with a future", ""]
        text += table(rows, base, args.min_actors)
    print("\n".join(text))
    if args.markdown:
        args.markdown.write_text("\n".join(text) + "\n")
        print(f"wrote {args.markdown}")


if __name__ == "__main__":
    main()
