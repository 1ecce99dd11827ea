"""Cost of one closed-loop replanning step (``rl_prior.planning.closed_loop``): the live scene to per-actor
samples (``build_samples``: priors, rasters), the forecast of every nearby actor, the plan; and beside it the
SUMO side per 0.5 s (five steps and the snapshots) and an episode's start (the replay from step 0). Then a
scenario's rows two ways, interleaved (``--ab-rounds``): each episode replayed from step 0 (``run_episode``)
against every episode in a fork of one start (``drive_scenario``, as ``rl-prior drive`` and the evidence run
drive them), wall and CPU seconds (this process and its children), their ratio per scenario.

Rows: the default model of ``configs/`` (its weights as initialised: a trained run's cost is the same
compute), a trained run when given (``--run``), the constant-velocity baseline and the privileged forecasts
(a forked 5 s look-ahead instead of samples and a forecaster). Episodes on the default data's scenarios
(``--scenarios FIRST:COUNT``, default 200:3: after the default run's own 200), reactive, 8 s (16 steps).

    python benchmarks/closed_loop_step.py [--scenarios 200:3 --threads 2 --samples 50 --run RUN --ab-rounds 2]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time
from collections.abc import Callable

import torch

from rl_prior.baselines import constant_velocity
from rl_prior.data.sumo import load_scenario
from rl_prior.data.sumo.live import LiveSimulation, scenario_start
from rl_prior.planning import closed_loop
from rl_prior.planning.closed_loop import PRIVILEGED, PlannerDriver, run_episode
from rl_prior.planning.evaluate import policy_forecaster


class Timed:
    """Wraps ``fn``, keeping the seconds of each call."""

    def __init__(self, fn: Callable) -> None:
        self.fn, self.seconds = fn, []

    def __call__(self, *args: object, **kwargs: object) -> object:
        t = time.perf_counter()
        out = self.fn(*args, **kwargs)
        self.seconds.append(time.perf_counter() - t)
        return out


class TimedDriver(PlannerDriver):
    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)
        self.seconds: list[float] = []

    def __call__(self, ctx: closed_loop.DriverContext):  # noqa: ANN204
        t = time.perf_counter()
        out = super().__call__(ctx)
        self.seconds.append(time.perf_counter() - t)
        return out


def default_policy(samples_of: Callable) -> tuple[torch.nn.Module, object]:
    """The default config's policy, built on an example batch, and the config."""
    from hydra import compose, initialize_config_dir

    from rl_prior.train import CONFIG_DIR, to_train_config
    from rl_prior.training.build import build_policy

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = to_train_config(compose("train"))
    return build_policy(cfg, samples_of()).eval(), cfg


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="200:3")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--samples", type=int, default=50)
    parser.add_argument("--run", default=None, help="a trained run directory to time as well")
    parser.add_argument("--ab-rounds", type=int, default=2, help="rounds of the replay / fork comparison (0: none)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    first, count = (int(x) for x in args.scenarios.split(":"))
    from rl_prior.data.sumo import SumoConfig

    sumo = SumoConfig()
    scenarios = [(load_scenario(n, sumo), scenario_start(n, sumo)) for n in range(first, first + count)]

    def example():  # noqa: ANN202
        from rl_prior.data.samples import build_samples

        batch, _ = build_samples(scenarios[0][0])
        return batch[:2]

    policy, _ = default_policy(example)
    forecasters = {
        "default model (initial weights)": policy_forecaster(policy, args.samples),
        "constant velocity": lambda b: constant_velocity(b, 11),
        "privileged (5 s look-ahead)": PRIVILEGED,
    }
    if args.run:
        from rl_prior.evaluate import load_run

        run_policy, cfg, _ = load_run(args.run)
        forecasters[f"run {args.run}"] = policy_forecaster(run_policy.eval(), args.samples, seed=cfg.seed)
    build = Timed(closed_loop.build_samples)
    closed_loop.build_samples = build  # the samples' share of a step
    start_s = []
    for _, start in scenarios:  # an episode's start: SUMO from step 0 to the scenario's first prediction time
        t = time.perf_counter()
        with LiveSimulation(start.seed, sumo) as sim:
            sim.run_to(start.first_step + closed_loop.START_STEP)
        start_s.append(time.perf_counter() - t)
    sumo_step, rows = [], []
    for name, forecaster in forecasters.items():
        timed_forecast = Timed(forecaster) if forecaster is not PRIVILEGED else forecaster
        build.seconds.clear()
        step_s: list[float] = []
        episodes = 0
        for sc, start in scenarios:
            driver = TimedDriver(timed_forecast)
            t = time.perf_counter()
            episode = run_episode(sc, start, sumo, driver, name=name)
            total = time.perf_counter() - t
            step_s += driver.seconds
            rest = total - sum(driver.seconds) - start_s[episodes]
            sumo_step.append(rest / max(len(driver.seconds), 1))
            episodes += 1
            del episode
        forecast = getattr(timed_forecast, "seconds", [])
        rows.append(
            (
                name,
                len(step_s),
                statistics.median(step_s) * 1e3,
                max(step_s) * 1e3,
                statistics.median(build.seconds) * 1e3 if build.seconds else float("nan"),
                statistics.median(forecast) * 1e3 if forecast else float("nan"),
            )
        )
    print(f"closed-loop replanning step, {count} episodes of 8 s on scenarios {args.scenarios}, {args.threads} threads")
    print("| forecaster | steps | median step (ms) | max step (ms) | samples (ms) | forecast (ms) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, n, med, top, samples, fc in rows:
        print(f"| {name} | {n} | {med:.0f} | {top:.0f} | {samples:.0f} | {fc:.0f} |")
    sumo_ms = statistics.median(sumo_step) * 1e3
    print(f"SUMO per replanning step (5 steps, snapshots, the SDV placed; median): {sumo_ms:.0f} ms")
    print(f"an episode's start (SUMO from step 0; median): {statistics.median(start_s) * 1e3:.0f} ms")
    if args.ab_rounds:
        learned = {k: v for k, v in forecasters.items() if v is not PRIVILEGED}
        replay_or_fork(first, scenarios, learned, sumo, args.ab_rounds)


def cpu_s() -> float:
    """CPU seconds of this process and its waited-for children (the forks), user and system."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def replay_or_fork(first: int, scenarios: list, forecasters: dict, sumo: object, rounds: int) -> None:
    """Scenarios ``first, first + 1, ...``'s rows (the expert, each forecaster and the privileged forecasts,
    at the default weight) driven each from step 0, then as forks of one start, in alternating order per
    round; prints seconds per scenario and the ratio (replay / fork), after checking both give the same
    metrics."""
    from rl_prior.drive import drive_scenario, row_drivers
    from rl_prior.planning.closed_loop import EXPERT
    from rl_prior.planning.closed_loop_metrics import episode_metrics

    torch.set_num_threads(1)  # as the forks run (``LiveSimulation.in_fork``): the same floats both ways
    drivers = row_drivers(forecasters)
    skip = ("scenario", "progress_weight", "progress_ratio", "wall_s", "load_s")
    times: dict[str, list[tuple[float, float]]] = {"replay": [], "fork": []}
    for r in range(rounds):
        for i, (sc, start) in enumerate(scenarios):
            got = {}
            for way in ("replay", "fork") if (r + i) % 2 == 0 else ("fork", "replay"):
                t, c = time.perf_counter(), cpu_s()
                if way == "replay":
                    expert = episode_metrics(run_episode(sc, start, sumo, EXPERT))["progress"]
                    rows = {k: episode_metrics(run_episode(sc, start, sumo, f()), expert) for k, f in drivers.items()}
                else:
                    rows = drive_scenario(first + i, sumo, drivers)
                times[way].append((time.perf_counter() - t, cpu_s() - c))
                got[way] = {k: {m: v for m, v in rows[k].items() if m not in skip} for k in drivers}
            assert got["replay"] == got["fork"], f"replay and fork differ on scenario {first + i}"
    names = ", ".join(name for name, _ in drivers)
    print(f"\na scenario's {len(drivers) + 1} rows (the expert, {names}), {len(scenarios)} scenarios x {rounds} "
          "rounds, alternating order; the same metrics both ways")  # fmt: skip
    print("| way | wall s / scenario (median) | CPU s / scenario (median, children included) |")
    print("| --- | ---: | ---: |")
    for way, ts in times.items():
        print(f"| {way} | {statistics.median(w for w, _ in ts):.2f} | {statistics.median(c for _, c in ts):.2f} |")
    wall = [a[0] / b[0] for a, b in zip(times["replay"], times["fork"], strict=True)]
    cpu = [a[1] / b[1] for a, b in zip(times["replay"], times["fork"], strict=True)]
    print(f"replay / fork: wall {statistics.median(wall):.2f}x, CPU {statistics.median(cpu):.2f}x (median over pairs)")


if __name__ == "__main__":
    main()
