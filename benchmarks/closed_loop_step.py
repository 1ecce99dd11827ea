"""Cost of one closed-loop replanning step (``rl_prior.planning.closed_loop``): the live scene to per-actor
samples (``build_samples``: priors, rasters), the forecast of every nearby actor, the plan; and beside it the
SUMO side per 0.5 s (five steps and the snapshots) and an episode's start (the replay from step 0).

Rows: the default model of ``configs/`` (its weights as initialised: a trained run's cost is the same
compute), a trained run when given (``--run``), the constant-velocity baseline and the privileged forecasts
(a forked 5 s look-ahead instead of samples and a forecaster). Episodes on the default data's scenarios
(``--scenarios FIRST:COUNT``, default 200:3: after the default run's own 200), reactive, 8 s (16 steps).

    python benchmarks/closed_loop_step.py [--scenarios 200:3 --threads 2 --samples 50 --run RUN]
"""

from __future__ import annotations

import argparse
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


if __name__ == "__main__":
    main()
