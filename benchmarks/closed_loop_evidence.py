"""Closed-loop evidence (issue 22): trained rows over seeds, the baselines and both references, reactive and
non-reactive, on many unseen simulations, with each planner row's frontier over the progress weight.

Every scenario of ``--scenarios FIRST:COUNT`` (default: ``--episodes`` after the first run's own scenarios) is
driven, in each mode of ``--modes``, by the expert (SUMO's driver), then by the planner on every run of
``--runs`` (``LABEL=DIR``, or ``DIR``: the label is the run's experiment; several runs of one label are its
seeds), on the constant-velocity and lane-following baselines and on the privileged forecasts, each under every
weight of ``--progress-weights`` (the default weight 0.2 always among them): ``rl_prior.drive.drive_scenario``,
as ``rl-prior drive`` drives them.

Resumable and crash-safe: every finished episode-row (mode, scenario, row, weight, its metrics and seconds) is
appended to ``OUT/episodes.jsonl`` and flushed to disk at once; a restart reads it back and drives only what is
missing, so an interrupted run loses at most the episode in flight (a torn last line is dropped). A scenario
SUMO cannot start is logged as skipped with the error, not retried. SUMO can also crash (a segfault): in an
episode (a forked child, ``LiveSimulation.in_fork``) the scenario is logged as skipped, the crash its reason,
and the run goes on; in the simulation to the start it ends the process (exit code 139): each scenario is
logged as begun and ended, and a restart with ``--skip-crashed`` logs the one left begun as skipped
(``EpisodeLog.crashed``); without it (after a kill) that scenario is driven again. So ``python ... ; while [
$? -eq 139 ]; do python ... --skip-crashed; done`` goes on past every crash.
``OUT/config.json`` holds what the log was
made with; a restart with other runs, scenarios, modes, weights, episode settings or episode code
(``closed_loop.CLOSED_LOOP_VERSION``) is refused, but more scenarios from the same first extend it (a few
skipped scenarios leave a range short of a round number); ``--report`` reads any log, with a warning.

Two ways to drive more scenarios in the same time, both off by default. ``--split-seeds``: a label's S runs
share its scenarios, the i-th scenario driven by the label's (i mod S)-th run only, so the k-th seeds of the
prior and the baseline face the same starts (paired) and each label still drives every scenario once.
``--sweep-trained-only``: the baselines and the privileged forecasts drive at the default weight only (their
frontier is not swept); the trained rows still sweep every weight, which the equal-progress reading needs.

``--shard I/N`` drives every N-th scenario from the I-th (0-based), so N processes of one core each share the
scenarios; each appends to its own ``OUT/episodes-shard-I-of-N.jsonl`` (no two writers on one file), and every
process, and ``--report``, reads every ``OUT/episodes*.jsonl``.

Printed per mode, on the scenarios every row has finished (the same episodes for every row): each row's metrics
(mean +- standard error over episodes; a label of several runs also as one row over its seeds, mean +- standard
error over seeds), each row's frontier (progress / at-fault per weight), the at-fault collision rate of every
row at equal progress (read on each run's curve at the mean progress of the ``--reference`` label's runs at the
default weight: ``closed_loop_metrics.at_equal_progress``), the change of ``--prior`` against ``--baseline``
there (the paper's claim: lower by >= 17 %) and paired episode by episode (the k-th seeds of both on the same
scenarios: ``closed_loop_metrics.paired_at_equal_progress``, the difference with its standard error over the
pairs and the episodes where only one of them collided), the frontier figure
``OUT/closed_loop_frontier_<mode>.png``, and the measured cost: seconds per episode per row (median and mean,
this machine, this load), and what ``--episodes`` would take. ``--report`` prints the tables of the log as it
is, driving nothing.

    python benchmarks/closed_loop_evidence.py --runs runs/ablation/reinforce_reach_route/seed{0,1,2} \\
        runs/ablation/mtp_only/seed{0,1,2} --episodes 1000 --out runs/closed-loop-evidence
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import statistics
import sys
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
from tqdm import tqdm

from rl_prior.baselines import BASELINES
from rl_prior.data.sumo import SumoError
from rl_prior.data.sumo.live import SumoCrash
from rl_prior.drive import (
    DEFAULT_PROGRESS_WEIGHT,
    EXPERT_ROW,
    PRIVILEGED_ROW,
    _load,
    drive_scenario,
    format_frontiers,
    format_rows,
    row_drivers,
    sweep_weights,
)
from rl_prior.metrics.forecasting import NUM_EVAL_SAMPLES
from rl_prior.planning.closed_loop import CLOSED_LOOP_VERSION, EpisodeConfig
from rl_prior.planning.closed_loop_figures import plot_closed_loop_frontier
from rl_prior.planning.closed_loop_metrics import at_equal_progress, over_seeds, paired_at_equal_progress, summarize
from rl_prior.planning.evaluate import policy_forecaster

MODES = ("reactive", "non-reactive")
DEFAULT_WEIGHTS = (0.05, 0.2, 0.6)  # below and above the default: rows of lower and higher progress both reach
CRASHED = "the process died driving it"  # how a scenario a crash ended is logged as skipped
PAPER_CHANGE = -17.0  # % the paper's open-loop collision change at equal progress


class EpisodeLog:
    """The append-only log ``path`` (jsonl): ``done[(mode, scenario)][(row, weight)]`` -> metrics, and
    ``skipped[(mode, scenario)]`` -> the error, read back from it and from the logs ``others`` (other shards'
    files, read only: their writers may be running). With ``path`` None it only reads ``others``
    (``closed_loop_compare.py``)."""

    def __init__(self, path: Path | None, others: Sequence[Path] = ()) -> None:
        self.path = path
        self.done: dict[tuple[str, int], dict[tuple[str, float | None], dict]] = defaultdict(dict)
        self.skipped: dict[tuple[str, int], str] = {}
        self.in_flight: tuple[str, int] | None = None  # a scenario begun and not ended: its process died
        for other in others:
            if other != path:
                self._read(other)
        self.in_flight = None  # the other writers' scenarios in flight are theirs
        if path is not None and path.exists() and (good := self._read(path)) < path.stat().st_size:
            with path.open("r+b") as f:  # a torn tail (killed mid-write) is cut, so appends start on a new line
                f.truncate(good)
        self._file = None  # opened at the first append: a ``--report`` writes no file

    def _read(self, path: Path) -> int:
        """Adds ``path``'s whole lines up to the first torn one; returns the bytes they take."""
        *lines, _tail = path.read_bytes().split(b"\n")  # ``_tail``: after the last newline, b"" or torn
        good = 0
        for line in lines:
            try:
                record = json.loads(line)
            except ValueError:
                break  # a torn line: dropped with what follows
            self._add(record)
            good += len(line) + 1
        return good

    def _add(self, record: dict) -> None:
        key = (record["mode"], record["scenario"])
        if "begun" in record:  # ``begin`` / ``end`` markers around a scenario (of this file's writer)
            self.in_flight = key if record["begun"] else None
        elif "skipped" in record:
            self.skipped[key] = record["skipped"]
        else:
            self.done[key][(record["row"], record["progress_weight"])] = record["metrics"]

    def append(self, record: dict) -> None:
        if self.path is None:
            raise ValueError("EpisodeLog: a log read from others only (path None) takes no appends")
        if self._file is None:
            self._file = self.path.open("a")
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        self._add(record)

    def crashed(self) -> tuple[str, int] | None:
        """The scenario this log's writer began and never ended (``in_flight``, read from ``path`` last): the
        process died in it, as a SUMO crash (a segfault) takes it; ``None`` when every begun one ended."""
        return self.in_flight

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def parse_run(text: str) -> tuple[str | None, str]:
    label, _, path = text.rpartition("=")
    return (label or None), path


def shard(text: str) -> tuple[int, int]:
    """``I/N`` -> (I, N), 0 <= I < N."""
    index, _, count = text.partition("/")
    try:
        i, n = int(index), int(count)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard wants I/N (e.g. 0/2), got {text!r}") from None
    if not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"--shard {text}: I must be in [0, N)")
    return i, n


def rows_due(
    keys: Sequence[tuple[str, float | None]], labels: Mapping[str, Sequence[str]], index: int, split_seeds: bool
) -> list[tuple[str, float | None]]:
    """The row keys the ``index``-th scenario of the range is driven by: all of ``keys``, or with
    ``split_seeds`` only the (index mod S)-th run of each label of S runs (``labels``: label -> run names)
    beside every row of no label (the expert, the baselines, the privileged forecasts)."""
    if not split_seeds:
        return list(keys)
    owned = {name for runs in labels.values() for name in runs}
    due = {runs[index % len(runs)] for runs in labels.values()}
    return [k for k in keys if k[0] not in owned or k[0] in due]


def mean_se(values: Sequence[float]) -> str:
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.2f}"
    return f"{statistics.mean(values):.2f} +- {statistics.stdev(values) / math.sqrt(len(values)):.2f}"


def report(
    log: EpisodeLog,
    mode: str,
    scenarios: Sequence[int],
    keys: Sequence[tuple[str, float | None]],
    labels: Mapping[str, list[str]],
    args: argparse.Namespace,
    due_rows: Mapping[int, Sequence[tuple[str, float | None]]] | None = None,
) -> dict:
    """Print the tables of ``mode`` (module docstring) on the scenarios where every row due (``due_rows``:
    scenario -> its row keys, ``rows_due``; default every key) finished; returns them."""
    due = {n: due_rows[n] if due_rows else keys for n in scenarios}
    complete = [n for n in scenarios if all(k in log.done.get((mode, n), {}) for k in due[n])]
    skipped = [n for n in scenarios if (mode, n) in log.skipped]
    split = "; each run of a label of S seeds drove every S-th of them" if getattr(args, "split_seeds", False) else ""
    died = sum(log.skipped[(mode, n)].startswith(CRASHED) for n in skipped)
    why = f"{len(skipped) - died} SUMO could not start, {died} SUMO crashed in"
    print(f"\n## {mode}: {len(complete)} scenarios every row due finished ({why}){split}")
    if not complete:
        return {}
    per = {k: [log.done[(mode, n)][k] for n in complete if k in due[n]] for k in keys}
    weights = sorted({w for _, w in keys if w is not None})
    default = {n: (n, None if n == EXPERT_ROW else DEFAULT_PROGRESS_WEIGHT) for n in dict.fromkeys(n for n, _ in keys)}
    rows = {n: per[key] for n, key in default.items() if per[key]}  # a run due on no finished scenario: none
    names = list(rows)
    labels = {label: kept for label, runs in labels.items() if (kept := [r for r in runs if r in rows])}
    planner = [n for n in names if n != EXPERT_ROW]
    curves = {n: [(w, per[(n, w)]) for w in weights if (n, w) in per] for n in planner}
    summaries = {n: summarize(eps) for n, eps in rows.items()}
    reference = labels.get(args.reference, [])
    if reference:
        progress = statistics.mean(summaries[n]["progress"] for n in reference)
        why = f"the mean progress of {args.reference} at weight {DEFAULT_PROGRESS_WEIGHT:g}"
    else:  # no such label: the first planner row
        progress, why = summaries[planner[0]]["progress"], f"the mean progress of {planner[0]}"
    for n in planner:
        summaries[n].update(at_equal_progress(curves[n], progress))
    for label, runs in labels.items():
        if len(runs) > 1:
            summaries[f"{label} (over {len(runs)} seeds)"] = over_seeds([summaries[n] for n in runs])
    print(format_rows(summaries))
    print()
    print(format_frontiers(curves))
    figure = plot_closed_loop_frontier(
        {n: summaries[n] for n in rows}, Path(args.out) / f"closed_loop_frontier_{mode}.png", curves, progress
    )
    print(f"\nwrote {figure} (every row's curve, its value at equal progress marked)")
    print(f"\nAt equal progress: {progress:.2f} m ({why}; each run's frontier, weights {weights})\n")
    print("| row | at-fault % at equal progress (over seeds; +- s.e. over episodes for one run) | with vehicles | "
          "weight there |\n| --- | --- | --- | --- |")  # fmt: skip
    at: dict[str, dict[str, list[float]]] = {"at_fault_collision": {}, "at_fault_vehicle_collision": {}}
    for label, runs in {**labels, **{n: [n] for n in planner if not any(n in r for r in labels.values())}}.items():
        cells = []
        for metric, per_label in at.items():
            key = f"{metric}_equal_progress"
            values = per_label[label] = [100 * summaries[r][key] for r in runs if key in summaries[r]]
            cell = mean_se(values)
            if len(runs) == 1 and values:
                cell += f" +- {100 * summaries[runs[0]].get(f'se/{key}', math.nan):.2f}"
            cells.append(cell)
        weight = [summaries[r]["progress_weight_equal_progress"] for r in runs
                  if "progress_weight_equal_progress" in summaries[r]]  # fmt: skip
        reach = len(at["at_fault_collision"][label])
        print(f"| {label} ({reach}/{len(runs)} runs reach it) | {cells[0]} | {cells[1]} | {mean_se(weight)} |")
    change = {}
    for metric, what in zip(at, ("at-fault collisions", "at-fault collisions with vehicles"), strict=True):
        prior, base = at[metric].get(args.prior), at[metric].get(args.baseline)
        if prior and base and statistics.mean(base) > 0:
            change[metric] = 100 * (statistics.mean(prior) / statistics.mean(base) - 1)
            verdict = "meets" if change[metric] <= PAPER_CHANGE else "misses"
            print(f"\n{args.prior} against {args.baseline} at equal progress: {change[metric]:+.1f} % {what} "
                  f"({verdict} the paper's {PAPER_CHANGE:.0f} %)")  # fmt: skip
        elif prior and base:
            print(f"\n{args.prior} against {args.baseline} at equal progress: {args.baseline} has none ({what})")
    paired = {}
    if args.prior in labels and args.baseline in labels:
        pairs = [(curves[a], curves[b]) for a, b in zip(labels[args.prior], labels[args.baseline], strict=False)]
        for metric in at:
            paired[metric] = p = paired_at_equal_progress(pairs, progress, metric)
            if p:
                z = p["difference"] / p["se/difference"] if p["se/difference"] > 0 else math.nan
                print(f"\nPaired episode by episode ({metric}; the k-th seeds of {args.prior} and {args.baseline} "
                      f"on the same scenarios, {p['pairs']} pairs): {100 * p['a']:.2f} % against {100 * p['b']:.2f} %,"
                      f" difference {100 * p['difference']:+.2f} +- {100 * p['se/difference']:.2f} points (z = "
                      f"{z:+.2f}); at fault where only {args.prior} was: {p['only_a']:.1f} episodes, only "
                      f"{args.baseline}: {p['only_b']:.1f}")  # fmt: skip
    cost = {
        n: [e["wall_s"] for w in ([None] if n == EXPERT_ROW else weights) for e in per.get((n, w), [])] for n in names
    }
    print("\nCost, seconds per episode per row (episode and metrics; this machine, this load):\n")
    print("| row | median s | mean s | episodes |")
    print("| --- | ---: | ---: | ---: |")
    for n, secs in cost.items():
        print(f"| {n} | {statistics.median(secs):.2f} | {statistics.mean(secs):.2f} | {len(secs)} |")
    loads = [e.get("load_s", 0.0) for e in per[(EXPERT_ROW, None)]]
    due_per_scenario = statistics.mean(len(due[n]) for n in complete)
    scenario_s = [sum(log.done[(mode, n)][k]["wall_s"] for k in due[n]) for n in complete]
    per_episode = statistics.mean(scenario_s) + statistics.mean(loads)
    per_row_episode = statistics.mean([x for s in cost.values() for x in s])
    hours = per_episode / 3600
    print(f"\nOne scenario, every row x weight due ({due_per_scenario:g} episode-rows) and its loading "
          f"({statistics.mean(loads):.2f} s): {per_episode:.1f} s on one core; {args.episodes} episodes in this "
          f"mode: {args.episodes * hours:.1f} h, 1,000: {1000 * hours:.1f} h (halve for two processes)")  # fmt: skip
    return {
        "episodes": len(complete),
        "skipped": skipped,
        "reference_progress": progress,
        "rows": summaries,
        "at_fault_equal_progress": at["at_fault_collision"],
        "at_fault_vehicle_equal_progress": at["at_fault_vehicle_collision"],
        "prior_change_pct": change.get("at_fault_collision"),
        "prior_change_vehicles_pct": change.get("at_fault_vehicle_collision"),
        "paired_equal_progress": paired,
        "seconds_per_episode_row": per_row_episode,
        "seconds_per_episode": per_episode,
    }


def extends(saved: dict, settings: dict) -> bool:
    """Whether ``settings`` are a log's ``saved`` ones with more scenarios after the same first: the scenarios
    already driven keep their shard and their seed (both follow the position in the range)."""
    (first, count), (new_first, new_count) = saved.get("scenarios", (None, 0)), settings["scenarios"]
    same = {k: v for k, v in saved.items() if k != "scenarios"} == {
        k: v for k, v in settings.items() if k != "scenarios"
    }
    return same and new_first == first and new_count > count


def main(argv: list[str] | None = None) -> int:
    from rl_prior.evaluate import load_run, scenario_range
    from rl_prior.training.data import sample_config

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="+", required=True, help="LABEL=DIR or DIR (the label: its experiment)")
    parser.add_argument("--episodes", type=int, default=1000, help="unseen scenarios after the first run's own")
    parser.add_argument("--scenarios", metavar="FIRST:COUNT", type=scenario_range, default=None)
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument("--progress-weights", nargs="+", type=float, default=list(DEFAULT_WEIGHTS), metavar="W")
    parser.add_argument("--samples", type=int, default=NUM_EVAL_SAMPLES, help="forecast samples per actor")
    parser.add_argument("--duration", type=float, default=8.0, help="seconds per episode")
    parser.add_argument("--prior", default="reinforce_reach_route", help="the prior row's label")
    parser.add_argument("--baseline", default="mtp_only", help="the row the prior is compared against")
    parser.add_argument("--reference", default=None, help="the label whose progress is 'equal' (default --prior)")
    parser.add_argument("--out", default="runs/closed-loop-evidence")
    parser.add_argument("--report", action="store_true", help="only print the tables of the log under --out")
    parser.add_argument("--split-seeds", action="store_true", help="a label's seeds share its scenarios (docstring)")
    parser.add_argument("--sweep-trained-only", action="store_true", help="baselines at the default weight only")
    parser.add_argument("--shard", type=shard, default=None, metavar="I/N", help="drive every N-th scenario from I")
    parser.add_argument(
        "--skip-crashed", action="store_true", help="the last run crashed (exit 139): skip the scenario it left"
    )
    args = parser.parse_args(argv)
    args.reference = args.reference or args.prior
    torch.set_num_threads(1)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a kill ends the scenario in flight cleanly
    forecasters, labels = {}, defaultdict(list)
    cfg = samples = scenarios = None
    for text in args.runs:
        label, run = parse_run(text)
        wanted = args.scenarios or (None if scenarios is None else (scenarios[0], len(scenarios)))
        policy, run_cfg, (first, count) = _load(run, wanted, load_run)
        if cfg is None:
            cfg, samples = run_cfg.data.sumo, sample_config(run_cfg)
            if args.scenarios is None:
                count = args.episodes
            scenarios = list(range(first, first + count))
        elif run_cfg.data.sumo != cfg:
            raise SystemExit(f"closed_loop_evidence: {run} simulates another SumoConfig than the first run")
        label = label or run_cfg.experiment
        name = f"{label} ({run})"
        if name in forecasters:
            raise SystemExit(f"closed_loop_evidence: {name} given twice")
        forecasters[name] = policy_forecaster(policy.eval(), args.samples, seed=run_cfg.seed)
        labels[label].append(name)
    forecasters.update({n: (lambda b, f=f: f(b, samples.num_waypoints)) for n, f in BASELINES.items()})
    weights = sweep_weights(args.progress_weights)
    drivers = row_drivers(forecasters, samples, weights)
    if args.sweep_trained_only:
        fixed = {*BASELINES, PRIVILEGED_ROW}
        drivers = {(n, w): d for (n, w), d in drivers.items() if n not in fixed or w == DEFAULT_PROGRESS_WEIGHT}
    keys = [(EXPERT_ROW, None), *drivers]

    due_rows = {n: rows_due(keys, labels, i, args.split_seeds) for i, n in enumerate(scenarios)}

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {"runs": args.runs, "scenarios": [scenarios[0], len(scenarios)], "modes": args.modes,
                "progress_weights": weights, "samples": args.samples, "duration": args.duration}  # fmt: skip
    for flag in ("split_seeds", "sweep_trained_only"):  # recorded only when on: older logs stay valid
        if getattr(args, flag):
            settings[flag] = True
    if CLOSED_LOOP_VERSION > 1:  # recorded from version 2 on: older logs are version 1
        settings["closed_loop_version"] = CLOSED_LOOP_VERSION
    saved = out / "config.json"
    previous = json.loads(saved.read_text()) if saved.exists() else None
    if previous is not None and extends(previous, settings) and not args.report:
        print(f"closed_loop_evidence: {out}'s scenarios extended to {settings['scenarios']}")
        saved.write_text(json.dumps(settings, indent=1))
    elif previous is not None and previous != settings:
        if not args.report:
            raise SystemExit(f"closed_loop_evidence: {out} holds a log made with {saved.read_text()}; not {settings}")
        print(f"closed_loop_evidence: reporting a log made with other settings: {saved.read_text()}")
    elif not args.report:
        saved.write_text(json.dumps(settings, indent=1))
    own = "episodes.jsonl" if args.shard is None else "episodes-shard-{}-of-{}.jsonl".format(*args.shard)
    log = EpisodeLog(out / own, sorted(out.glob("episodes*.jsonl")))
    if args.skip_crashed and not args.report and (crashed := log.crashed()) is not None:
        died = CRASHED + " (a SUMO crash: a segfault ends the process); not retried"
        log.append({"mode": crashed[0], "scenario": crashed[1], "skipped": died})
        log.append({"mode": crashed[0], "scenario": crashed[1], "begun": False})
        print(f"closed_loop_evidence: {crashed[0]} scenario {crashed[1]} skipped: {died}")
    mine = scenarios if args.shard is None else scenarios[args.shard[0] :: args.shard[1]]
    total = len(args.modes) * sum(len(due_rows[n]) for n in mine)
    finished = sum(
        len([k for k in due_rows[n] if k in log.done.get((m, n), {})])
        if (m, n) not in log.skipped
        else len(due_rows[n])
        for m in args.modes
        for n in mine
    )
    per_scenario = total / max(1, len(args.modes) * len(mine))
    print(f"closed-loop evidence: {len(forecasters) - len(BASELINES)} runs, {per_scenario:g} episode-rows per scenario "
          f"and mode ({len(weights)} weights: {weights}), {len(scenarios)} scenarios from {scenarios[0]}, "
          f"modes {args.modes}{'' if args.shard is None else ', shard {}/{}'.format(*args.shard)}; "
          f"{finished}/{total} already in {out}")  # fmt: skip
    if not args.report:
        bar = tqdm(total=total, initial=finished, unit="episode-row", smoothing=0.05)
        for mode in args.modes:
            config = EpisodeConfig(duration_s=args.duration, reactive=mode == "reactive")
            for n in mine:
                if (mode, n) in log.skipped:
                    continue
                bar.set_description(f"{mode} {n}")

                def on_row(key: tuple[str, float | None], metrics: dict, mode: str = mode, n: int = n) -> None:
                    log.append(
                        {"mode": mode, "scenario": n, "row": key[0], "progress_weight": key[1], "metrics": metrics}
                    )
                    bar.update(1)

                if all(k in log.done.get((mode, n), {}) for k in due_rows[n]):
                    continue
                log.append({"mode": mode, "scenario": n, "begun": True})
                try:
                    due = {k: drivers[k] for k in due_rows[n] if k in drivers}
                    drive_scenario(n, cfg, due, config, None, log.done.get((mode, n), {}), on_row)
                except SumoError as err:  # SUMO could not start it, or crashed in an episode's fork
                    left = len([k for k in due_rows[n] if k not in log.done.get((mode, n), {})])
                    why = f"{CRASHED} ({err}); not retried" if isinstance(err, SumoCrash) else str(err)
                    log.append({"mode": mode, "scenario": n, "skipped": why})
                    bar.update(left)
                finally:  # also on SIGTERM (SystemExit) and Ctrl-C: only a crash leaves a scenario begun
                    log.append({"mode": mode, "scenario": n, "begun": False})
        bar.close()
        log.close()
        log = EpisodeLog(out / own, sorted(out.glob("episodes*.jsonl")))  # the other shards' episodes since
    results = {mode: report(log, mode, scenarios, keys, labels, args, due_rows) for mode in args.modes}
    log.close()
    (out / "summary.json").write_text(json.dumps(results, indent=1, default=float))
    print(f"\nwrote {out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
