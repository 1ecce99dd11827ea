"""The paper's ablation (Tables 3/4) on the default data: one training run per row and seed, then the table.

Each row is ``configs/experiment/<row>.yaml`` (or a named variant: ``--variant name=override,override``, e.g. a
candidate form of the prior) trained with the same data and budget (``--steps``, default ``EVIDENCE_STEPS``)
and evaluated on the same held-out split (the default SUMO data's held-out half) with 50 smooth samples per
actor. Runs go to ``<out>/<row>/seed<S>``; a finished run (its ``metrics.json``) is read back, an interrupted one
resumes from its checkpoint, so the script can be stopped and started again. The table gives, per row, the
training steps and the mean +- std over its seeds of FLE, meanADE, minADE and the point forecast's ADE per
action, the per-action actor counts, and the constant-velocity and lane-following baselines on the same actors;
it is printed and written to ``<out>/ablation.md|.csv``.

Run (repo root): ``python benchmarks/ablation.py`` (every row, seed 0), ``python benchmarks/ablation.py --rows
mtp_only reinforce_reach_route --seeds 0 1 2 -- threads=1 data.workers=1`` (one core per run: two such commands
side by side on a 2-core machine; 13-16 min per run); ``--table`` only prints what the runs under ``--out`` hold;
``--relative mtp_only`` adds each row's change against that row (the prior's form candidates); ``--paper`` prints
each row of the paper's Table 3 beside this data's (means over seeds) and both changes against MTP alone.
Planning columns (Tables 2/4): ``rl-prior evaluate <out>/<row>/seed<S> ...`` on the same runs writes them into
each run's ``metrics.json``; ``--planning mtp_only`` then prints them per row (means +- std over seeds) beside the
paper's Table 4, and each row's collision, at-fault collision and L2 *at equal progress*: read off each run's
progress frontier (``rl_prior.planning.frontier``) at the given row's mean progress, with the change against it
(``--planning-metrics metrics-scenarios-F-C.json``: the same on unseen simulator scenarios, ``rl-prior evaluate
--scenarios F:C``).
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import time
from collections.abc import Sequence
from pathlib import Path

from hydra import compose, initialize_config_dir

from rl_prior.planning.costs import CostWeights
from rl_prior.planning.figures import plot_progress_frontier
from rl_prior.planning.frontier import PROGRESS_KEY, equal_progress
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
    "reinforce_reach_route_paper",
)
ACTIONS = ("straight", "left", "right")
EVIDENCE_STEPS = 4000
"""The ablation's default budget, 13-16 min per run on one core. At the main job's 1500 steps the forecasters are
still far from converged; beyond 4000 mtp_only keeps improving until about 8000 steps (BENCHMARKS.md, the
plateau figures), where the prior's row was checked too."""
METRICS = (("FLE %", "fle", 100.0), ("meanADE m", "mean_ade", 1.0), ("minADE m", "min_ade", 1.0),
           ("pointADE m", "point_ade", 1.0))  # fmt: skip


PAPER_TABLE_3 = {  # row: FLE % straight/left/right, meanADE m, minADE m (Casas et al. 2020, Table 3)
    "mtp_only": ((10.07, 47.92, 39.60), (2.35, 4.53, 4.89), (0.53, 1.39, 1.26)),
    "reconstruction": ((10.08, 48.02, 38.21), (2.37, 4.48, 4.85), (0.53, 1.32, 1.24)),
    "centerline_mean": ((11.95, 53.78, 46.11), (2.80, 11.07, 9.03), (0.63, 2.07, 1.95)),
    "reachable_mean": ((9.68, 47.65, 39.73), (2.24, 4.98, 5.12), (0.55, 1.58, 1.53)),
    "centerline_reparam": ((7.22, 40.21, 30.66), (2.36, 4.81, 5.24), (0.57, 1.80, 1.90)),
    "reachable_reparam": ((6.84, 37.75, 27.55), (2.29, 4.46, 4.91), (0.56, 1.68, 1.86)),
    "reinforce_reach": ((6.74, 41.57, 29.80), (2.25, 4.47, 4.82), (0.55, 1.68, 1.65)),
    "reinforce_reach_route": ((6.28, 39.13, 28.07), (2.17, 4.16, 4.57), (0.54, 1.60, 1.51)),
}


PAPER_TABLE_4 = {  # row: collision % up to 5 s, L2 m @ 5 s, lat. acc. m/s2, jerk m/s3, progress m @ 5 s (Table 4)
    "mtp_only": (3.33, 5.52, 2.77, 2.56, 33.11),
    "reconstruction": (3.58, 5.54, 2.80, 2.56, 33.10),
    "centerline_mean": (3.94, 5.72, 2.81, 2.75, 32.40),
    "reachable_mean": (3.30, 5.46, 2.75, 2.55, 32.99),
    "centerline_reparam": (3.61, 5.52, 2.70, 2.56, 33.00),
    "reachable_reparam": (3.25, 5.49, 2.70, 2.52, 33.04),
    "reinforce_reach": (3.00, 5.45, 2.70, 2.51, 33.02),
    "reinforce_reach_route": (2.75, 5.43, 2.67, 2.47, 33.09),
}
AT_EQUAL_PROGRESS = (
    ("collision %", "planning_collision", 100.0),
    ("at-fault %", "planning_at_fault_collision", 100.0),
    ("L2 5s m", "planning_l2_5s", 1.0),
)
PLANNING = AT_EQUAL_PROGRESS + (
    ("lat. acc.", "planning_lateral_acceleration", 1.0),
    ("jerk", "planning_jerk", 1.0),
    ("progress m", "planning_progress_5s", 1.0),
    ("violator recall %", "recall_violator", 100.0),
    ("compliant recall %", "recall_compliant", 100.0),
)


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``name=a=1,b=2`` -> ``("name", ["a=1", "b=2"])``."""
    name, _, overrides = text.partition("=")
    if not name or not overrides:
        raise argparse.ArgumentTypeError(f"--variant wants name=override[,override...], got {text!r}")
    return name, overrides.split(",")


def run_one(out: Path, row: str, overrides: list[str], seed: int, extra: list[str]) -> dict:
    """Train (or resume, or read back) one row at one seed; its ``metrics.json`` with the baselines."""
    run_dir = out / row / f"seed{seed}"
    metrics_path = run_dir / "metrics.json"
    if metrics_path.exists():
        return json.loads(metrics_path.read_text())
    args = [*overrides, *extra, f"seed={seed}", f"run_dir={run_dir}", "progress=false"]
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = to_train_config(compose("train", overrides=args))
    t0 = time.perf_counter()
    result = train(cfg)
    metrics = dict(result.metrics)
    metrics["baselines"] = result.baselines
    metrics["train_s"] = time.perf_counter() - t0
    metrics["steps"] = result.steps
    metrics_path.write_text(json.dumps(metrics, indent=1, default=str))
    print(f"{row} seed {seed}: done in {metrics['train_s']:.0f} s", flush=True)
    return metrics


def cell(values: list[float]) -> str:
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.2f}"
    return f"{statistics.mean(values):.2f} +- {statistics.stdev(values):.2f}"


def row_runs(row_dir: Path, metrics: str = "metrics.json") -> list[dict]:
    """The ``metrics`` file of each ``<row_dir>/seed*`` run that has one, in seed order, each with its run
    folder's name under ``"run"``."""
    return [{**json.loads(p.read_text()), "run": p.parent.name} for p in sorted(row_dir.glob(f"seed*/{metrics}"))]


def table(out: Path) -> tuple[list[str], list[list[str]]]:
    """Header and rows: every ``<out>/<row>/seed*/metrics.json``, then the baselines of the first run."""
    header = (
        ["model", "seeds", "steps"] + [f"{m} {a}" for m, _, _ in METRICS for a in ACTIONS] + [f"n {a}" for a in ACTIONS]
    )
    rows, baselines = [], None
    for row_dir in sorted(p for p in out.iterdir() if p.is_dir()):
        runs = row_runs(row_dir)
        if not runs:
            continue
        line = [row_dir.name, str(len(runs)), "/".join(sorted({str(r.get("steps", "?")) for r in runs}))]
        for _, key, scale in METRICS:
            line += [cell([r[f"{key}/{a}"] * scale for r in runs if f"{key}/{a}" in r]) for a in ACTIONS]
        line += ["/".join(str(r.get(f"count/mean_ade/{a}", 0)) for r in runs) for a in ACTIONS]
        rows.append(line)
        baselines = baselines or runs[0].get("baselines")
    for name, b in (baselines or {}).items():
        line = [name, "-", "-"]
        for _, key, scale in METRICS:
            line += [cell([b[f"{key}/{a}"] * scale] if f"{key}/{a}" in b else []) for a in ACTIONS]
        line += [str(b.get(f"count/mean_ade/{a}", 0)) for a in ACTIONS]
        rows.append(line)
    return header, rows


def relative_table(out: Path, reference: str) -> list[str]:
    """Markdown lines: per row, the change of FLE, meanADE and minADE against row ``reference`` (means over
    seeds, per action, %), and the point forecast's ADE (m)."""
    means = {}
    for row_dir in sorted(p for p in out.iterdir() if p.is_dir()):
        runs = row_runs(row_dir)
        if runs:
            means[row_dir.name] = (len(runs), {k: statistics.mean(r[k] for r in runs) for k in runs[0]
                                               if all(isinstance(r.get(k), float) for r in runs)})  # fmt: skip
    if reference not in means:
        raise SystemExit(f"--relative {reference}: no runs of that row under {out}")
    base = means[reference][1]
    lines = [f"| row (seeds) | FLE vs {reference} | meanADE | minADE | pointADE m |", "| --- | --- | --- | --- | --- |"]
    for name, (n, m) in means.items():
        if name == reference:
            continue
        cells = [" / ".join(f"{100 * (m[f'{key}/{a}'] / base[f'{key}/{a}'] - 1):+.0f}" for a in ACTIONS) + " %"
                 for key in ("fle", "mean_ade", "min_ade")]  # fmt: skip
        cells.append(" / ".join(f"{m[f'point_ade/{a}']:.2f}" for a in ACTIONS))
        lines.append(f"| {name} ({n}) | " + " | ".join(cells) + " |")
    return lines


def paper_table(out: Path) -> list[str]:
    """Markdown lines: each row of ``PAPER_TABLE_3`` with runs under ``out``, its means over seeds beside the
    paper's values, then both changes against MTP alone (%), per action."""
    ours = {}
    for row in PAPER_TABLE_3:
        runs = row_runs(out / row)
        if runs:
            ours[row] = (len(runs), [[statistics.mean(r[f"{key}/{a}"] * scale for r in runs) for a in ACTIONS]
                                     for _, key, scale in METRICS[:3]])  # fmt: skip
    if "mtp_only" not in ours:
        raise SystemExit(f"--paper: no mtp_only runs under {out}")
    fmt = lambda v: " / ".join(f"{x:.2f}" for x in v)  # noqa: E731
    change = lambda v, b: " / ".join(f"{100 * (x / y - 1):+.0f}" for x, y in zip(v, b, strict=True))  # noqa: E731
    names = [name for name, _, _ in METRICS[:3]]
    lines = ["| row (seeds) | " + " | ".join(f"{n} here | {n} paper" for n in names) + " |", "|" + " --- |" * 7]
    for row, (n, values) in ours.items():
        lines.append(
            f"| {row} ({n}) | "
            + " | ".join(f"{fmt(v)} | {fmt(p)}" for v, p in zip(values, PAPER_TABLE_3[row], strict=True))
            + " |"
        )
    lines += ["", "| row: change vs mtp_only (%) | " + " | ".join(f"{n} here | {n} paper" for n in names) + " |",
              "|" + " --- |" * 7]  # fmt: skip
    base, paper_base = ours["mtp_only"][1], PAPER_TABLE_3["mtp_only"]
    for row, (_, values) in ours.items():
        if row != "mtp_only":
            cells = [
                f"{change(v, b)} | {change(p, pb)}"
                for v, b, p, pb in zip(values, base, PAPER_TABLE_3[row], paper_base, strict=True)
            ]
            lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return lines


def planning_table(out: Path, reference: str, metrics: str = "metrics.json", at: Sequence[float] = ()) -> list[str]:
    """Markdown lines: per row with planned runs, the planning columns (means +- std over seeds) and the paper's
    Table 4 values; then, at ``reference``'s mean progress and at each progress in ``at`` (m), every row's
    collision, at-fault collision and L2 (``equal_progress_table``)."""
    planned = {}
    for row_dir in sorted(p for p in out.iterdir() if p.is_dir()):
        runs = [r for r in row_runs(row_dir, metrics) if PROGRESS_KEY in r]
        if runs:
            planned[row_dir.name] = runs
    if reference not in planned:
        raise SystemExit(f"--planning {reference}: no planned runs of that row under {out} (rl-prior evaluate first)")
    header = [name for name, _, _ in PLANNING]
    lines = ["| row (seeds, scenes) | " + " | ".join(header) + " | paper: collision / L2 / lat. / jerk / progress |",
             "|" + " --- |" * (len(header) + 2)]  # fmt: skip
    for row, runs in planned.items():
        cells = [cell([r[f"{key}/all"] * scale for r in runs if f"{key}/all" in r]) for _, key, scale in PLANNING]
        paper = " / ".join(f"{v:.2f}" for v in PAPER_TABLE_4[row]) if row in PAPER_TABLE_4 else "-"
        scenes = "/".join(str(r["count/planning_collision/all"]) for r in runs)
        lines.append(f"| {row} ({len(runs)}, {scenes}) | " + " | ".join(cells) + f" | {paper} |")
    progress = statistics.mean(r[PROGRESS_KEY] for r in planned[reference])
    lines += ["", *equal_progress_table(planned, reference, progress, f"the mean progress of {reference}")]
    figure = out / f"progress_frontier{Path(metrics).stem.removeprefix('metrics')}.png"
    frontiers, colors = {}, {}
    for i, (row, runs) in enumerate(planned.items()):
        for r in runs:
            frontiers[f"{row} {r['run']}"] = r.get("planning_frontier", [])
            colors[f"{row} {r['run']}"] = f"C{i}"
    plot_progress_frontier(frontiers, figure, CostWeights().progress, progress, colors)
    lines += ["", f"wrote {figure} (every run's frontier, one colour per row)"]
    for metres in at:
        lines += ["", *equal_progress_table(planned, reference, metres, "--at-progress")]
    return lines


def equal_progress_table(planned: dict[str, list[dict]], reference: str, progress: float, why: str) -> list[str]:
    """Markdown lines: every row's collision, at-fault collision and L2 at ``progress`` (m), read off each of
    its runs' ``planning_frontier``, means +- std over the runs that reach it, and the change against
    ``reference`` there (%)."""
    at = {
        row: [equal_progress(r.get("planning_frontier", []), progress) for r in runs] for row, runs in planned.items()
    }
    means = {
        row: {
            key: [v[f"{key}_equal_progress/all"] * scale for v in values if f"{key}_equal_progress/all" in v]
            for _, key, scale in AT_EQUAL_PROGRESS
        }
        for row, values in at.items()
    }
    names = [name for name, _, _ in AT_EQUAL_PROGRESS]
    lines = [f"At equal progress: {progress:.2f} m ({why}; each run's frontier)", "",
             "| row (seeds on it) | " + " | ".join(f"{n} | vs {reference}" for n in names) + " | weight there |",
             "|" + " --- |" * (2 * len(names) + 2)]  # fmt: skip
    base = means[reference]
    for row, values in at.items():
        cells = []
        for _, key, _ in AT_EQUAL_PROGRESS:
            v, b = means[row][key], base[key]
            defined = v and b and statistics.mean(b) != 0
            change = f"{100 * (statistics.mean(v) / statistics.mean(b) - 1):+.1f} %" if defined else "-"
            cells += [cell(v), change]
        weight = [v["planning_progress_weight_equal_progress/all"] for v in values if v.get(
            "count/planning_progress_weight_equal_progress/all")]  # fmt: skip
        n = sum(1 for v in values if v.get("count/planning_collision_equal_progress/all"))
        lines.append(f"| {row} ({n}/{len(values)}) | " + " | ".join(cells) + f" | {cell(weight)} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", nargs="*", default=list(ROWS), help="experiments (configs/experiment)")
    parser.add_argument("--variant", action="append", type=parse_variant, default=[], help="name=overrides")
    parser.add_argument("--seeds", nargs="*", type=int, default=[0])
    parser.add_argument("--out", default="runs/ablation")
    parser.add_argument("--steps", type=int, default=EVIDENCE_STEPS, help="training steps of every run")
    parser.add_argument("--table", action="store_true", help="only print the table of the runs under --out")
    parser.add_argument("--relative", metavar="ROW", help="also print every row's change against ROW (%%)")
    parser.add_argument("--paper", action="store_true", help="also print the rows beside the paper's Table 3")
    parser.add_argument("--planning", metavar="ROW", help="also print the planning table, at ROW's progress too")
    parser.add_argument("--at-progress", nargs="*", type=float, default=[], help="--planning: also at these m")
    parser.add_argument(
        "--planning-metrics",
        default="metrics.json",
        help="the runs' file the planning table reads (rl-prior evaluate --scenarios F:C writes "
        "metrics-scenarios-F-C.json)",
    )
    parser.add_argument("overrides", nargs="*", help="training overrides for every row (e.g. threads=1)")
    args = parser.parse_args()
    out = Path(args.out)
    if not args.table:
        plan = [(row, [f"experiment={row}"]) for row in args.rows] + list(args.variant)
        for seed in args.seeds:  # seed-major: a stopped script has every row at the first seeds
            for row, overrides in plan:
                run_one(out, row, overrides, seed, [f"optim.steps={args.steps}", *args.overrides])
    header, rows = table(out)
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    text = "\n".join(lines)
    print(f"{out} (held-out split, 50 smooth samples per actor; n = actors per seed)\n{text}")
    (out / "ablation.md").write_text(text + "\n")
    with open(out / "ablation.csv", "w", newline="") as f:
        csv.writer(f).writerows([header, *rows])
    print(f"wrote {out / 'ablation.md'} and {out / 'ablation.csv'}")
    if args.relative:
        print("\n" + "\n".join(relative_table(out, args.relative)))
    if args.paper:
        print("\n" + "\n".join(paper_table(out)))
    if args.planning:
        print("\n" + "\n".join(planning_table(out, args.planning, args.planning_metrics, args.at_progress)))


if __name__ == "__main__":
    main()
