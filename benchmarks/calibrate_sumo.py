"""Calibrate the SUMO source's driver and demand parameters against real scenes, by a seeded search.

    RL_PRIOR_DATA_ROOT=/work/shared/data/av2 python benchmarks/calibrate_sumo.py --log calibration.jsonl

Each candidate of ``rl_prior.data.sumo.calibration.SEARCH_SPACE`` is simulated (``--seeds``, one
simulation per seed, ``--windows`` windows each), its traffic statistics computed, and scored by
``calibration.objective`` against the real scenes of ``--fit`` (pooled): per calibration feature (``--features
dynamics``: also the signed speed change per speed band, the speed change given the speed) the ratio
W1 / the uncalibrated source's W1, their mean and largest averaged. The search: the uncalibrated source
first (the baseline), ``--init`` Latin-hypercube candidates, then ``--local`` Gaussian steps around the best
so far (the step shrinking from 0.2 of each range by 10 % a step to 0.05). Every evaluation is appended to
``--log`` (JSON lines) and a rerun reads it back, so an interrupted search continues where it stopped, a
longer ``--local`` extends it, and a finished one only reports.

The noise: the uncalibrated source on ``--noise-seeds`` (other simulations) scored against the baseline on
``--seeds``; its distance from 1 is what two samples of the same parameters differ by.

The pick: the ``--top`` best are scored again on ``--noise-seeds`` and the best mean of the two scores is
the calibrated source (the minimum of one noisy score is biased low).

The report: the picked candidate and the uncalibrated source on ``--report-seeds`` (the default training
source's simulations, at its full length), per real source and pooled, per feature W1 uncalibrated vs
calibrated and their ratio, and the mean speed and |speed change over 5 s|.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.stats import qmc

from rl_prior.data.scenario import Scenario
from rl_prior.data.sources import ScenarioSource, load_all
from rl_prior.data.sumo import SumoConfig, SumoError, simulate
from rl_prior.data.sumo.calibration import (
    CALIBRATION_FEATURES,
    SEARCH_SPACE,
    Score,
    objective,
    parameters_of,
    with_parameters,
)
from rl_prior.data.traffic_stats import PREDICTED, TrafficFeatures, TrafficStatsConfig, distances, traffic_features

REAL_SOURCES = ("av2_sensor", "av2_forecasting")


def sumo_features(cfg: SumoConfig, seeds: list[int], config: TrafficStatsConfig) -> TrafficFeatures:
    """The traffic features of every scenario of simulations ``seeds``; a failed simulation raises."""
    scenes = [s for seed in seeds for s in simulate(seed, cfg).scenarios if isinstance(s, Scenario)]
    simulate.cache_clear()  # a candidate is simulated once: keep no recordings
    return traffic_features(scenes, config)


def real_scenes(kinds: list[str], root: str | None) -> dict[str, list[Scenario]]:
    out = {}
    for kind in kinds:
        scenes, failures = load_all(ScenarioSource(kind=kind, root=root))
        if failures or not scenes:
            raise SystemExit(f"{kind}: {len(scenes)} scenarios, {len(failures)} failed: {failures[:3]}")
        out[kind] = scenes
    return out


def unit_points(args: argparse.Namespace, log: dict[str, dict]) -> list[tuple[str, np.ndarray | None]]:
    """The search's candidates so far, as unit-cube points; a local step needs the best evaluated before it,
    so this is called again after each evaluation (``None``: the baseline)."""
    d = len(SEARCH_SPACE)
    points: list[tuple[str, np.ndarray | None]] = [("baseline", None)]
    lhs = qmc.LatinHypercube(d=d, seed=args.seed).random(args.init)
    points += [(f"lhs{i}", u) for i, u in enumerate(lhs)]
    for i in range(args.local):
        evaluated = [(log[key(p)]["objective"], p) for _, p in points if p is not None and key(p) in log]
        if len(evaluated) < len(points) - 1:  # an earlier candidate is not evaluated yet
            break
        best = min(evaluated, key=lambda e: e[0])[1]
        step = max(0.05, 0.2 * 0.9**i)  # independent of --local, so a longer rerun extends the same search
        rng = np.random.default_rng([args.seed, i])
        points.append((f"local{i}", np.clip(best + rng.normal(0.0, step, d), 0.0, 1.0)))
    return points


def values_of(u: np.ndarray | None) -> dict[str, float | str] | None:
    return None if u is None else {p.path: p.value(float(x)) for p, x in zip(SEARCH_SPACE, u, strict=True)}


def key(u: np.ndarray | None) -> str:
    return json.dumps(values_of(u), sort_keys=True)


def score_entry(name: str, u: np.ndarray | None, score: Score | None, seconds: float, error: str = "") -> dict:
    return {
        "name": name,
        "unit": None if u is None else [float(x) for x in u],
        "values": values_of(u),
        "objective": math.inf if score is None else score.objective,
        "ratios": {} if score is None else score.ratios,
        "seconds": round(seconds, 1),
        "error": error,
    }


def fmt(x: float) -> str:
    return "n.a." if x is None or not math.isfinite(x) else f"{x:.3g}"


def report_table(
    real: dict[str, TrafficFeatures],
    uncal: TrafficFeatures,
    cal: TrafficFeatures,
    names: tuple[str, ...],
    fitted: tuple[str, ...] = CALIBRATION_FEATURES,
) -> list[str]:
    """Per real source: W1 uncalibrated, calibrated, their ratio (``*``: a feature of ``fitted``)."""
    cols = " | ".join(f"{k}: W1 uncal / cal / ratio" for k in real)
    lines = [f"| feature | {cols} |", "| --- |" + " ---: |" * len(real)]
    d_u = {k: distances(f.values[PREDICTED], uncal.values[PREDICTED]) for k, f in real.items()}
    d_c = {k: distances(f.values[PREDICTED], cal.values[PREDICTED]) for k, f in real.items()}
    for name in names:
        cells = []
        for k in real:
            if name not in d_u[k] or name not in d_c[k]:
                cells.append("n.a.")
                continue
            u, c = d_u[k][name].w1, d_c[k][name].w1
            cells.append(f"{fmt(u)} / {fmt(c)} / {fmt(c / u if u > 0 else math.nan)}")
        lines.append(f"| {name}{' *' if name in fitted else ''} | " + " | ".join(cells) + " |")
    for k in real:
        ratios = [d_c[k][n].w1 / d_u[k][n].w1 for n in fitted if n in d_u[k] and d_u[k][n].w1 > 0]
        lines.append(
            f"{k}: mean ratio over the calibration features {fmt(float(np.mean(ratios)))}, max {fmt(max(ratios))}"
        )
    return lines


def speed_figures(features: dict[str, TrafficFeatures]) -> list[str]:
    lines = [
        "| source | moving | mean speed (m/s) | mean abs speed change 5 s (m/s) | p90 |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for k, f in features.items():
        v = f.values[PREDICTED]
        dv = v["speed_change_5s"]
        lines.append(
            f"| {k} | {len(v['speed'])} | {v['speed'].mean():.2f} | {dv.mean():.2f} | {np.percentile(dv, 90):.2f} |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", required=True, help="JSON lines of every evaluation (read back on a rerun)")
    parser.add_argument("--fit", action="append", choices=REAL_SOURCES, help="repeat; default av2_sensor")
    parser.add_argument("--root", help="AV2 data root (default: rl_prior.paths.av2_root)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001], help="simulations per candidate")
    parser.add_argument("--noise-seeds", type=int, nargs="+", default=[2000, 2001])
    parser.add_argument("--windows", type=int, default=10, help="scenario windows per simulation (default 20)")
    parser.add_argument("--init", type=int, default=40, help="Latin-hypercube candidates")
    parser.add_argument("--local", type=int, default=40, help="local steps around the best")
    parser.add_argument("--seed", type=int, default=0, help="seeds the search")
    parser.add_argument("--top", type=int, default=5, help="best candidates scored again on --noise-seeds")
    parser.add_argument("--report-seeds", type=int, nargs="*", default=[0, 1], help="none: no report")
    parser.add_argument(
        "--features",
        choices=("calibration", "dynamics"),
        default="calibration",
        help="what the objective matches: CALIBRATION_FEATURES (the default source's fit), or those and the "
        "signed speed change per speed band (the speed change given the speed); a log holds one choice",
    )
    args = parser.parse_args()
    fit = list(dict.fromkeys(args.fit or ["av2_sensor"]))
    config = TrafficStatsConfig()
    features = CALIBRATION_FEATURES
    if args.features == "dynamics":
        features = (*CALIBRATION_FEATURES, *config.banded_speed_changes())
    base = SumoConfig.uncalibrated()  # the search starts from, and is scored against, the source before the fit
    search_base = replace(base, scenarios_per_simulation=args.windows)

    start = time.perf_counter()
    real = real_scenes(list(REAL_SOURCES), args.root)
    real_f = {k: traffic_features(v, config) for k, v in real.items()}
    fit_f = traffic_features([s for k in fit for s in real[k]], config)
    print(
        f"real scenes: {', '.join(f'{k} {len(v)}' for k, v in real.items())}; fit on {'+'.join(fit)} "
        f"({fit_f.counts[PREDICTED]['moving']} moving actor-samples), {time.perf_counter() - start:.1f} s"
    )

    log_path = Path(args.log)
    log: dict[str, dict] = {}
    rescored: dict[str, dict] = {}  # the best candidates again, on the noise seeds
    if log_path.exists():
        for line in log_path.read_text().splitlines():
            entry = json.loads(line)
            target = rescored if entry.get("rescore") else log
            target[json.dumps(entry["values"], sort_keys=True)] = entry
        print(f"{log_path}: {len(log)} evaluations read back")

    t = time.perf_counter()
    baseline_f = sumo_features(search_base, args.seeds, config)
    baseline = distances(fit_f.values[PREDICTED], baseline_f.values[PREDICTED])
    print(
        f"baseline (uncalibrated) on seeds {args.seeds}: {baseline_f.counts[PREDICTED]['moving']} moving "
        f"actor-samples, {time.perf_counter() - t:.1f} s"
    )
    noise = objective(fit_f, sumo_features(search_base, args.noise_seeds, config), baseline, features)
    print(
        f"noise: the uncalibrated source on seeds {args.noise_seeds} scores {noise.objective:.3f} (1 = the "
        "baseline); per feature " + ", ".join(f"{k} {v:.2f}" for k, v in noise.ratios.items())
    )

    while True:
        points = unit_points(args, log)
        todo = [(name, u) for name, u in points if key(u) not in log]
        if not todo:
            break
        name, u = todo[0]
        t = time.perf_counter()
        cfg = search_base if u is None else with_parameters(search_base, values_of(u))
        try:
            score = objective(fit_f, sumo_features(cfg, args.seeds, config), baseline, features)
            entry = score_entry(name, u, score, 0)
        except SumoError as err:
            simulate.cache_clear()
            entry = score_entry(name, u, None, 0, str(err)[:300])
        entry["seconds"] = round(time.perf_counter() - t, 1)
        log[key(u)] = entry
        with log_path.open("a") as fh:
            fh.write(json.dumps(entry) + "\n")
        best = min(log.values(), key=lambda e: e["objective"])
        print(
            f"{name}: {fmt(entry['objective'])} in {entry['seconds']} s (best {best['name']} {fmt(best['objective'])})"
            + (f" failed: {entry['error']}" if entry["error"] else ""),
            flush=True,
        )

    # a noisy objective's minimum is biased low (the winner's curse): the best few are scored again on other
    # simulations and the pick is the best mean of the two scores
    top = sorted(log.values(), key=lambda e: e["objective"])[: args.top]
    for entry in top:
        k = json.dumps(entry["values"], sort_keys=True)
        if k not in rescored:
            u = None if entry["unit"] is None else np.array(entry["unit"])
            cfg = search_base if u is None else with_parameters(search_base, values_of(u))
            score = objective(fit_f, sumo_features(cfg, args.noise_seeds, config), baseline, features)
            again = score_entry(entry["name"], u, score, 0)
            rescored[k] = {**again, "rescore": True}
            with log_path.open("a") as fh:
                fh.write(json.dumps(rescored[k]) + "\n")
    print(
        f"\nthe best {len(top)} of {len(log)} by the objective, again on seeds {args.noise_seeds} "
        f"(noise {abs(noise.objective - 1):.3f}):"
    )
    for entry in top:
        again = rescored[json.dumps(entry["values"], sort_keys=True)]["objective"]
        print(
            f"  {entry['name']}: {entry['objective']:.3f} and {again:.3f}, mean {(entry['objective'] + again) / 2:.3f}"
        )
    best = min(top, key=lambda e: e["objective"] + rescored[json.dumps(e["values"], sort_keys=True)]["objective"])
    print(f"picked {best['name']}:")
    print(json.dumps(best["values"], indent=1))
    print(
        "per feature W1 / the baseline's on the fit seeds: "
        + ", ".join(f"{k} {v:.2f}" for k, v in best["ratios"].items())
    )

    if not args.report_seeds:
        return
    calibrated = with_parameters(base, best["values"] or parameters_of(base))
    report = {"sumo uncalibrated": sumo_features(base, args.report_seeds, config)}
    report["sumo calibrated"] = sumo_features(calibrated, args.report_seeds, config)
    pooled = {**real_f, "pooled": traffic_features([s for v in real.values() for s in v], config)}
    print(f"\nreport: simulations {args.report_seeds} at the default length; calibration features marked *")
    tables = report_table(
        pooled, report["sumo uncalibrated"], report["sumo calibrated"], config.feature_names(), features
    )
    print("\n".join(tables))
    print()
    print("\n".join(speed_figures({**report, **pooled})))


if __name__ == "__main__":
    main()
