"""``rl-prior drive RUN [RUN ...]``: closed-loop episodes (``rl_prior.planning.closed_loop``) on simulator
scenarios none of the runs saw.

Every scenario of ``--scenarios FIRST:COUNT`` (default: the 10 after the first run's own) is driven from its
first prediction time for 8 s by the planner on each run's forecasts, then by the constant-velocity and
lane-following baselines, the privileged forecasts (the simulation's true next 5 s: the floor) and SUMO's own
driver (the expert: the progress reference), reactive (SUMO drives the others) or, with ``--non-reactive``,
the others replaying the recording. Prints one row per forecaster (mean +- standard error over episodes; runs
of one experiment also as one row over seeds), writes every episode's metrics to ``closed_loop.json`` and,
unless ``--no-figures``, each row's episode of the first scenario as a strip and the rows' at-fault
collisions against progress to ``figures-closed-loop/`` (``rl_prior.planning.closed_loop_figures``).

``--progress-weights W ...`` sweeps the planner's progress weight (``CostWeights.progress``; the default
0.2 is driven too and is the rows' table): every planner row drives every episode under each weight, so it
is a collision / progress curve (printed, drawn, in ``closed_loop.json`` under ``frontier``), and every row's
at-fault and any collision are read on its curve at the mean progress of the first run at the default
weight (``closed_loop_metrics.at_equal_progress``): the comparison the paper makes, since a forecaster that
makes the planner bolder collides more for that alone. It costs one episode per weight and row.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path

import torch

from rl_prior.baselines import BASELINES
from rl_prior.data.samples import SampleConfig
from rl_prior.data.scenario import Scenario
from rl_prior.data.sumo import SumoConfig, load_scenario
from rl_prior.data.sumo.live import scenario_start
from rl_prior.metrics.forecasting import NUM_EVAL_SAMPLES
from rl_prior.planning.closed_loop import (
    CLOSED_LOOP_PROPOSALS,
    PRIVILEGED,
    Driver,
    EpisodeConfig,
    EpisodeStart,
    PlannerDriver,
    drive_episode,
    episode_start,
)
from rl_prior.planning.closed_loop_metrics import (
    CLOSED_LOOP_METRICS,
    FrontierCurve,
    at_equal_progress,
    episode_metrics,
    frontier_points,
    over_seeds,
    summarize,
)
from rl_prior.planning.costs import CostWeights
from rl_prior.planning.evaluate import Forecaster, policy_forecaster
from rl_prior.planning.planner import PlannerConfig

EXPERT_ROW = "expert (SUMO driver)"
PRIVILEGED_ROW = "privileged (true next 5 s)"
DEFAULT_EPISODES = 10
DEFAULT_PROGRESS_WEIGHT = CostWeights().progress
RowKey = tuple[str, float | None]
"""A row and the planner's progress weight it drove with (None: the expert, no planner)."""


def sweep_weights(progress_weights: Sequence[float] | None) -> list[float]:
    """The progress weights each planner row drives with: ``progress_weights`` sorted, the planner's default
    (``DEFAULT_PROGRESS_WEIGHT``, the rows' table) added; only the default without a sweep."""
    weights = sorted({float(w) for w in progress_weights or ()} | {DEFAULT_PROGRESS_WEIGHT})
    if weights[0] < 0:
        raise ValueError(f"rl-prior drive: a negative progress weight rewards standing still: {weights}")
    return weights


def row_drivers(
    forecasters: dict[str, Forecaster],
    sample_config: SampleConfig | None = None,
    progress_weights: Sequence[float] | None = None,
) -> dict[RowKey, Callable[[], Driver]]:
    """(row, progress weight) -> a new driver, for the planner on each of ``forecasters`` (name ->
    forecaster) and on the privileged forecasts, under each weight of ``sweep_weights``, with the
    closed-loop proposals (``CLOSED_LOOP_PROPOSALS``); the drivers at the default weight keep their forecasts (for
    the strips)."""
    out: dict[RowKey, Callable[[], Driver]] = {}
    for name, f in [*forecasters.items(), (PRIVILEGED_ROW, PRIVILEGED)]:
        for w in sweep_weights(progress_weights):
            planner = PlannerConfig(CLOSED_LOOP_PROPOSALS, weights=replace(CostWeights(), progress=w))
            keep = f is not PRIVILEGED and w == DEFAULT_PROGRESS_WEIGHT
            out[(name, w)] = lambda f=f, p=planner, k=keep: PlannerDriver(f, p, samples=sample_config, keep_forecasts=k)
    return out


def drive_scenario(
    n: int,
    cfg: SumoConfig,
    drivers: Mapping[RowKey, Callable[[], Driver]],
    config: EpisodeConfig | None = None,
    figure_dir: Path | None = None,
    done: Mapping[RowKey, dict] | None = None,
    on_row: Callable[[RowKey, dict], None] | None = None,
) -> dict[RowKey, dict]:
    """Scenario ``n`` driven by the expert (``(EXPERT_ROW, None)``), then by each of ``drivers``: row key ->
    its episode's metrics (``episode_metrics``, the progress ratio against the expert's episode from the same
    start, ``"scenario"``, ``"progress_weight"`` and the seconds the episode took, ``"wall_s"``, beside; the
    expert's also ``"load_s"``, the scenario's loading and its simulation to the start). The simulation runs
    to the start once and each episode drives a fork of it (``LiveSimulation.in_fork``). Rows in ``done``
    (their metrics) are not driven again; ``on_row`` is called with each row as it ends. With
    ``figure_dir``, each row's episode at the default weight is drawn there (``plot_episode_strip``)."""
    config = config or EpisodeConfig()
    out = dict(done or {})
    todo = [(EXPERT_ROW, None), *drivers]
    if all(k in out for k in todo):
        return out
    t = time.perf_counter()
    scenario: Scenario = load_scenario(n, cfg)
    with episode_start(scenario, scenario_start(n, cfg), cfg) as at:  # simulated to the start once
        load_s = time.perf_counter() - t
        for key in todo:  # each row in a fork of the start: identical starts, no replay from step 0
            name, w = key
            if key in out:
                continue
            t = time.perf_counter()
            expert = None if w is None else out[(EXPERT_ROW, None)]["progress"]
            draw = figure_dir if figure_dir is not None and w in (None, DEFAULT_PROGRESS_WEIGHT) else None
            driver = None if w is None else drivers[key]()
            metrics = at.sim.in_fork(lambda _, d=driver, k=key, e=expert, f=draw: _row(at, d, k, config, e, f), name)
            if w is None:
                metrics.update(progress_ratio=1.0, load_s=load_s)
            metrics = {"scenario": n, **({} if w is None else {"progress_weight": w}), **metrics}
            metrics["wall_s"] = time.perf_counter() - t  # the episode and its metrics
            out[key] = metrics
            if on_row is not None:
                on_row(key, metrics)
    return out


def _row(
    at: EpisodeStart,
    driver: Driver | None,
    key: RowKey,
    config: EpisodeConfig,
    expert_progress: float | None,
    figure_dir: Path | None,
) -> dict:
    """Row ``key``'s episode from ``at`` (in a fork: it drives ``at.sim`` on) and its metrics, the episode
    drawn in ``figure_dir`` (``plot_episode_strip``) unless None."""
    from rl_prior.planning.closed_loop_figures import plot_episode_strip

    episode = drive_episode(at, driver, config, key[0])
    if figure_dir is not None:
        plot_episode_strip(episode, figure_dir / f"closed_loop_{_slug(key[0])}.png")
    return episode_metrics(episode, expert_progress)


def drive_rows(
    forecasters: dict[str, Forecaster],
    scenarios: list[int],
    cfg: SumoConfig,
    config: EpisodeConfig | None = None,
    sample_config: SampleConfig | None = None,
    figure_dir: Path | None = None,
    progress_weights: Sequence[float] | None = None,
) -> tuple[dict[str, list[dict]], dict[str, FrontierCurve]]:
    """Every scenario driven by the expert, then by the planner on each of ``forecasters`` (name ->
    forecaster) and on the privileged forecasts (``drive_scenario``), under each progress weight of
    ``sweep_weights(progress_weights)``: (row name -> per-episode metrics at the default weight, row name ->
    its frontier: ``(weight, per-episode metrics)`` per weight; empty without ``progress_weights``). With
    ``figure_dir``, each row's episode of the first scenario is drawn there."""
    drivers = row_drivers(forecasters, sample_config, progress_weights)
    per: dict[RowKey, list[dict]] = {key: [] for key in [(EXPERT_ROW, None), *drivers]}
    for n in scenarios:
        draw = figure_dir if n == scenarios[0] else None
        for key, metrics in drive_scenario(n, cfg, drivers, config, draw).items():
            per[key].append(metrics)
    names = [*forecasters, PRIVILEGED_ROW]
    rows = {EXPERT_ROW: per[(EXPERT_ROW, None)], **{n: per[(n, DEFAULT_PROGRESS_WEIGHT)] for n in names}}
    weights = sweep_weights(progress_weights)
    frontiers = {n: [(w, per[(n, w)]) for w in weights] for n in names} if progress_weights else {}
    return rows, frontiers


def row_summaries(
    rows: Mapping[str, list[dict]],
    frontiers: Mapping[str, FrontierCurve],
    reference: str,
    experiments: Mapping[str, list[str]] | None = None,
) -> tuple[dict[str, dict], float | None]:
    """(row name -> ``summarize`` of its episodes, with the values of ``at_equal_progress`` on its frontier
    at ``reference``'s mean progress; experiments of several runs (name -> their rows) also as one row
    ``"<experiment> (over N seeds)"`` (``over_seeds``), the reference progress (None without frontiers))."""
    summaries = {name: summarize(episodes) for name, episodes in rows.items()}
    progress = summaries[reference].get("progress") if frontiers else None
    if progress is not None:
        for name, curve in frontiers.items():
            summaries[name].update(at_equal_progress(curve, progress))
    for experiment, names in (experiments or {}).items():
        if len(names) > 1:
            summaries[f"{experiment} (over {len(names)} seeds)"] = over_seeds([summaries[n] for n in names])
    return summaries, progress


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name.split(" (")[0]).strip("_")


COLUMNS = (
    ("at-fault coll. %", "at_fault_collision", 100.0),
    ("at fault, vehicles %", "at_fault_vehicle_collision", 100.0),
    ("coll. %", "collision", 100.0),
    ("SUMO coll. %", "sumo_collision", 100.0),
    ("red light %", "red_light", 100.0),
    ("progress m", "progress", 1.0),
    ("progress / expert", "progress_ratio", 1.0),
    ("TTC<1s %", "ttc_below_1s", 100.0),
    ("lat. acc.", "lateral_acceleration", 1.0),
    ("jerk", "jerk", 1.0),
    ("score", "score", 1.0),
    ("s driven", "duration_s", 1.0),
)
EQUAL_PROGRESS_COLUMNS = (
    ("at-fault @ eq. progress %", "at_fault_collision_equal_progress", 100.0),
    ("at fault, vehicles @ eq. progress %", "at_fault_vehicle_collision_equal_progress", 100.0),
    ("coll. @ eq. progress %", "collision_equal_progress", 100.0),
    ("weight there", "progress_weight_equal_progress", 1.0),
)


def format_rows(summaries: dict[str, dict[str, float | int]]) -> str:
    """A Markdown table: one row per summary, each column ``mean +- standard error`` (the columns at equal
    progress where some row has them)."""
    swept = any(EQUAL_PROGRESS_COLUMNS[0][1] in s for s in summaries.values())
    columns = COLUMNS + (EQUAL_PROGRESS_COLUMNS if swept else ())
    head = "| row | n | " + " | ".join(c[0] for c in columns) + " |"
    lines = [head, "|" + " --- |" * (len(columns) + 2)]
    for name, s in summaries.items():
        n = s.get("count/score", s.get("seeds", 0))
        cells = []
        for _, key, scale in columns:
            if key not in s:
                cells.append("-")
                continue
            se = s.get(f"se/{key}")
            cells.append(f"{scale * s[key]:.2f}" + ("" if se is None or se != se else f" +- {scale * se:.2f}"))
        lines.append(f"| {name} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_frontiers(frontiers: Mapping[str, FrontierCurve]) -> str:
    """A Markdown table: per row, at each progress weight, ``progress m / at-fault %`` (means over episodes)."""
    weights = sorted({w for curve in frontiers.values() for w, _ in curve})
    lines = ["| row: progress m / at-fault % | " + " | ".join(f"w = {w:g}" for w in weights) + " |"]
    lines.append("|" + " --- |" * (len(weights) + 1))
    for name, curve in frontiers.items():
        at = {p["progress_weight"]: p for p in frontier_points(curve)}
        cells = [
            f"{at[w]['progress']:.1f} / {100 * at[w]['at_fault_collision']:.1f}"
            if w in at and "progress" in at[w]
            else "-"
            for w in weights
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from rl_prior.evaluate import load_run, scenario_range
    from rl_prior.training.data import sample_config

    parser = argparse.ArgumentParser(prog="rl-prior drive", description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run directories (with checkpoint.pt) of simulator runs")
    parser.add_argument("--scenarios", metavar="FIRST:COUNT", type=scenario_range, default=None)
    parser.add_argument("--non-reactive", action="store_true", help="the others replay the recording")
    parser.add_argument("--samples", type=int, default=NUM_EVAL_SAMPLES, help="forecast samples per actor")
    parser.add_argument("--duration", type=float, default=8.0, help="seconds per episode")
    parser.add_argument("--out", default=None, help="where to write closed_loop.json (default: the first run)")
    parser.add_argument("--no-figures", action="store_true", help="skip the episode strips and the frontier")
    parser.add_argument(
        "--progress-weights",
        nargs="+",
        type=float,
        default=None,
        metavar="W",
        help=f"sweep the planner's progress weight (default {DEFAULT_PROGRESS_WEIGHT:g}, always driven too): "
        "every planner row drives every episode once per weight, a collision / progress curve per row, and the "
        "rows compared at the first run's progress",
    )
    args = parser.parse_args(argv)
    config = EpisodeConfig(duration_s=args.duration, reactive=not args.non_reactive)
    torch.set_num_threads(1)
    forecasters: dict[str, Forecaster] = {}
    experiments: dict[str, list[str]] = {}
    cfg = scenarios = samples = None
    for run in args.runs:
        policy, run_cfg, (first, count) = _load(run, args.scenarios, load_run)
        if cfg is None:
            cfg, samples = run_cfg.data.sumo, sample_config(run_cfg)
            scenarios = list(range(first, first + count))
        elif run_cfg.data.sumo != cfg:
            raise ValueError(f"rl-prior drive: {run} simulates another SumoConfig than {args.runs[0]}")
        name = f"{run_cfg.experiment} ({run})"
        forecasters[name] = policy_forecaster(policy.eval(), args.samples, seed=run_cfg.seed)
        experiments.setdefault(run_cfg.experiment, []).append(name)
    forecasters.update({n: (lambda b, f=f: f(b, samples.num_waypoints)) for n, f in BASELINES.items()})
    out = Path(args.out or args.runs[0])
    figures = None if args.no_figures else out / "figures-closed-loop"
    rows, frontiers = drive_rows(forecasters, scenarios, cfg, config, samples, figures, args.progress_weights)
    reference = next(iter(forecasters))  # the first run
    summaries, progress = row_summaries(rows, frontiers, reference, experiments)
    mode = "reactive" if config.reactive else "non-reactive"
    print(f"closed loop, {mode}, {len(scenarios)} episodes of {config.duration_s:g} s (scenarios {scenarios[0]}..)")
    if progress is not None:
        weights = sweep_weights(args.progress_weights)
        print(f"at equal progress: {progress:.2f} m, the mean progress of {reference} at weight "
              f"{DEFAULT_PROGRESS_WEIGHT:g}; each row read on its frontier (weights {weights})")  # fmt: skip
    print(format_rows(summaries))
    if frontiers:
        print()
        print(format_frontiers(frontiers))
    out.mkdir(parents=True, exist_ok=True)
    saved = out / "closed_loop.json"
    record = {"mode": mode, "scenarios": scenarios, "rows": summaries, "episodes": rows}
    if frontiers:
        record |= {
            "reference": reference,
            "reference_progress": progress,
            "frontier": {name: frontier_points(curve) for name, curve in frontiers.items()},
            "frontier_episodes": {name: {str(w): eps for w, eps in curve} for name, curve in frontiers.items()},
        }
    saved.write_text(json.dumps(record, indent=1))
    print(f"wrote {saved}")
    if figures is not None:
        from rl_prior.planning.closed_loop_figures import plot_closed_loop_frontier

        path = plot_closed_loop_frontier(summaries, figures / "closed_loop_frontier.png", frontiers, progress)
        print(f"wrote {path} and the strips")
    return 0


def _load(
    run: str, scenarios: tuple[int, int] | None, load_run: Callable
) -> tuple[torch.nn.Module, object, tuple[int, int]]:
    """A run's policy and config, and the scenarios to drive (``scenarios``, default the
    ``DEFAULT_EPISODES`` after the run's own): ``load_run`` on (at most two of) them, which checks they are
    not the run's own; a missing run or a non-SUMO run is named first."""
    from omegaconf import OmegaConf

    from rl_prior.config import schema, upgrade
    from rl_prior.training.checkpoint import CHECKPOINT, load_checkpoint

    state = load_checkpoint(Path(run) / CHECKPOINT) if (Path(run) / CHECKPOINT).is_file() else None
    if state is None:
        raise FileNotFoundError(f"rl-prior drive: {run} is not a run directory (no {CHECKPOINT} in it)")
    data = OmegaConf.merge(schema(), upgrade(state["config"])).data
    if data.source != "sumo":
        raise ValueError(f"rl-prior drive: {run} was trained on {data.source!r}; closed loop needs the SUMO source")
    first, count = scenarios or (data.scenario_seed + data.num_scenarios, DEFAULT_EPISODES)
    policy, cfg, _ = load_run(run, scenarios=(first, min(count, 2)))
    return policy, cfg, (first, count)


__all__ = [
    "CLOSED_LOOP_METRICS",
    "drive_rows",
    "drive_scenario",
    "format_frontiers",
    "format_rows",
    "main",
    "row_drivers",
    "row_summaries",
    "sweep_weights",
]
