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
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

import torch

from rl_prior.baselines import BASELINES
from rl_prior.data.samples import SampleConfig
from rl_prior.data.scenario import Scenario
from rl_prior.data.sumo import SumoConfig, load_scenario
from rl_prior.data.sumo.live import scenario_start
from rl_prior.metrics.forecasting import NUM_EVAL_SAMPLES
from rl_prior.planning.closed_loop import PRIVILEGED, EpisodeConfig, PlannerDriver, run_episode
from rl_prior.planning.closed_loop_metrics import CLOSED_LOOP_METRICS, episode_metrics, over_seeds, summarize
from rl_prior.planning.evaluate import Forecaster, policy_forecaster

EXPERT_ROW = "expert (SUMO driver)"
PRIVILEGED_ROW = "privileged (true next 5 s)"
DEFAULT_EPISODES = 10


def drive_rows(
    forecasters: dict[str, Forecaster],
    scenarios: list[int],
    cfg: SumoConfig,
    config: EpisodeConfig | None = None,
    sample_config: SampleConfig | None = None,
    figure_dir: Path | None = None,
) -> dict[str, list[dict[str, float]]]:
    """Every scenario driven by the expert, then by the planner on each of ``forecasters`` (name ->
    forecaster) and on the privileged forecasts: row name -> per-episode metrics (``episode_metrics``, the
    progress ratio against the expert's episode from the same start). With ``figure_dir``, each row's
    episode of the first scenario is drawn there (``plot_episode_strip``)."""
    from rl_prior.planning.closed_loop_figures import plot_episode_strip

    config = config or EpisodeConfig()
    rows: dict[str, list[dict[str, float]]] = {EXPERT_ROW: [], **{n: [] for n in forecasters}, PRIVILEGED_ROW: []}
    drivers: dict[str, Callable[[], object]] = {
        **{
            n: (lambda f=f: PlannerDriver(f, samples=sample_config, keep_forecasts=True))
            for n, f in forecasters.items()
        },
        PRIVILEGED_ROW: lambda: PlannerDriver(PRIVILEGED, samples=sample_config),
    }
    for n in scenarios:
        scenario: Scenario = load_scenario(n, cfg)
        start = scenario_start(n, cfg)
        draw = figure_dir is not None and n == scenarios[0]
        episode = run_episode(scenario, start, cfg, None, config, EXPERT_ROW)
        expert = {**episode_metrics(episode), "progress_ratio": 1.0}
        rows[EXPERT_ROW].append({"scenario": n, **expert})
        if draw:
            plot_episode_strip(episode, figure_dir / f"closed_loop_{_slug(EXPERT_ROW)}.png")
        for name, make in drivers.items():
            episode = run_episode(scenario, start, cfg, make(), config, name)
            rows[name].append({"scenario": n, **episode_metrics(episode, expert["progress"])})
            if draw:
                plot_episode_strip(episode, figure_dir / f"closed_loop_{_slug(name)}.png")
    return rows


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name.split(" (")[0]).strip("_")


COLUMNS = (
    ("at-fault coll. %", "at_fault_collision", 100.0),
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


def format_rows(summaries: dict[str, dict[str, float | int]]) -> str:
    """A Markdown table: one row per summary, each column ``mean +- standard error``."""
    head = "| row | n | " + " | ".join(c[0] for c in COLUMNS) + " |"
    lines = [head, "|" + " --- |" * (len(COLUMNS) + 2)]
    for name, s in summaries.items():
        n = s.get("count/score", s.get("seeds", 0))
        cells = []
        for _, key, scale in COLUMNS:
            if key not in s:
                cells.append("-")
                continue
            se = s.get(f"se/{key}")
            cells.append(f"{scale * s[key]:.2f}" + ("" if se is None or se != se else f" +- {scale * se:.2f}"))
        lines.append(f"| {name} | {n} | " + " | ".join(cells) + " |")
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
    rows = drive_rows(forecasters, scenarios, cfg, config, samples, figures)
    summaries = {name: summarize(episodes) for name, episodes in rows.items()}
    for experiment, names in experiments.items():
        if len(names) > 1:
            summaries[f"{experiment} (over {len(names)} seeds)"] = over_seeds([summaries[n] for n in names])
    mode = "reactive" if config.reactive else "non-reactive"
    print(f"closed loop, {mode}, {len(scenarios)} episodes of {config.duration_s:g} s (scenarios {scenarios[0]}..)")
    print(format_rows(summaries))
    out.mkdir(parents=True, exist_ok=True)
    saved = out / "closed_loop.json"
    saved.write_text(json.dumps({"mode": mode, "scenarios": scenarios, "rows": summaries, "episodes": rows}, indent=1))
    print(f"wrote {saved}")
    if figures is not None:
        from rl_prior.planning.closed_loop_figures import plot_closed_loop_frontier

        print(f"wrote {plot_closed_loop_frontier(summaries, figures / 'closed_loop_frontier.png')} and the strips")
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


__all__ = ["CLOSED_LOOP_METRICS", "drive_rows", "format_rows", "main"]
