"""Calibrating the SUMO source against real scenes: the parameters searched, their ranges, and the objective.

The search (``benchmarks/calibrate_sumo.py``) simulates candidates of ``SEARCH_SPACE`` and scores each by
``objective``: per feature of ``CALIBRATION_FEATURES`` of the forecaster's actors (``traffic_stats.PREDICTED``),
the *ratio* of its W1 to the real scenes over the uncalibrated source's W1 to them; the objective is the mean
of the mean and the largest ratio. A ratio is the normalised W1 of ``traffic_stats.distances`` reweighted by
1 / the uncalibrated one, so every feature counts by how much of its gap is closed (the target: each at most
half), not by the real distribution's spread, which made the yaw rate (real IQR 0.003-0.015 rad/s) dominate
the plain mean; the largest ratio keeps one feature from being traded away for the others (the mean alone
took the mean speed 2.5x farther from the real one while halving the rest). The real scenes are any list of
``Scenario``s (AV2 forecasting, sensor logs, later WOMD).

Not in the objective: ``lateral_offset`` (SUMO without its sublane model drives on the centerline; no
parameter here moves it) and ``stopped_at_red`` (real logs have no signal states).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from rl_prior.data.sumo.config import CAR_FOLLOW_MODELS, DriverConfig, SumoConfig
from rl_prior.data.traffic_stats import PREDICTED, Distance, TrafficFeatures, distances

CALIBRATION_FEATURES: tuple[str, ...] = (
    "speed",
    "speed_change_1s",
    "speed_change_3s",
    "speed_change_5s",
    "accel_lon",
    "jerk",
    "yaw_rate",
    "time_headway",
    "turn_left",
    "turn_right",
)
"""The features the calibration matches (module docstring: why not the lateral offset and red lights)."""


@dataclass(frozen=True)
class Parameter:
    """One searched parameter: ``path`` is a ``SumoConfig`` field or ``driver.<DriverConfig field>``; a
    number in ``[low, high]``, or one of ``choices``."""

    path: str
    low: float = 0.0
    high: float = 1.0
    choices: tuple[str, ...] = ()

    def value(self, u: float) -> float | str:
        """The value at ``u`` in [0, 1] (a choice: the ``u``-th share of them); numbers rounded to 3 digits."""
        if not 0.0 <= u <= 1.0:
            raise ValueError(f"Parameter {self.path}: unit coordinate {u} is not in [0, 1]")
        if self.choices:
            return self.choices[min(int(u * len(self.choices)), len(self.choices) - 1)]
        return round(self.low + u * (self.high - self.low), 3)


SEARCH_SPACE: tuple[Parameter, ...] = (
    Parameter("driver.speed_factor", 0.7, 1.2),
    Parameter("driver.speed_dev", 0.0, 0.3),
    Parameter("driver.accel", 0.8, 3.0),
    Parameter("driver.decel", 1.5, 4.5),
    Parameter("driver.sigma", 0.0, 1.0),
    Parameter("driver.tau", 0.8, 2.5),
    Parameter("driver.min_gap", 1.0, 4.0),
    Parameter("driver.car_follow_model", choices=("Krauss", "IDM", "EIDM")),
    Parameter("entry_rate", 0.08, 0.3),
    Parameter("green_scale", 0.6, 2.5),
    Parameter("turn_left", 0.05, 0.45),
    Parameter("turn_right", 0.05, 0.45),
)
"""What the search varies, and over which ranges (SUMO's passenger-car defaults and the uncalibrated
source inside each)."""

_DRIVER_FIELDS = set(DriverConfig.__dataclass_fields__)
_SUMO_FIELDS = set(SumoConfig.__dataclass_fields__) - {"driver"}
assert all(m in CAR_FOLLOW_MODELS for p in SEARCH_SPACE for m in p.choices)


def with_parameters(base: SumoConfig, values: Mapping[str, float | str]) -> SumoConfig:
    """``base`` with ``values`` (path -> value, paths as in ``Parameter``) set; an unknown path raises."""
    driver, top = {}, {}
    for path, value in values.items():
        section, _, name = path.rpartition(".")
        if section == "driver" and name in _DRIVER_FIELDS:
            driver[name] = value
        elif not section and name in _SUMO_FIELDS:
            top[name] = value
        else:
            raise ValueError(f"unknown SUMO parameter {path!r}: a SumoConfig field or driver.<DriverConfig field>")
    return replace(base, driver=replace(base.driver, **driver), **top)


def parameters_of(cfg: SumoConfig, space: Sequence[Parameter] = SEARCH_SPACE) -> dict[str, float | str | None]:
    """The values of ``space``'s parameters in ``cfg`` (None: SUMO's default)."""
    out = {}
    for p in space:
        section, _, name = p.path.rpartition(".")
        out[p.path] = getattr(cfg.driver if section else cfg, name)
    return out


@dataclass(frozen=True)
class Score:
    """A candidate's ``objective`` and, per feature, its distance to the real scenes and W1 / the baseline's."""

    objective: float
    distances: dict[str, Distance]
    ratios: dict[str, float]


def objective(
    real: TrafficFeatures,
    simulated: TrafficFeatures,
    baseline: Mapping[str, Distance],
    features: Sequence[str] = CALIBRATION_FEATURES,
) -> Score:
    """(mean + max) / 2 over ``features`` of the ratios W1(simulated, real) / W1(baseline, real) of the
    ``PREDICTED`` group (``baseline``: ``distances`` of the uncalibrated source to the same real scenes; so the
    baseline scores 1). A feature missing from
    either side, or with a zero baseline distance, raises: the score would silently mean something else."""
    dist = distances(real.values[PREDICTED], simulated.values[PREDICTED])
    ratios = {}
    for name in features:
        if name not in dist or name not in baseline or not baseline[name].w1 > 0:
            raise ValueError(f"calibration objective: feature {name!r} is missing or has no baseline distance")
        ratios[name] = dist[name].w1 / baseline[name].w1
    value = 0.5 * (float(np.mean(list(ratios.values()))) + max(ratios.values()))
    return Score(value if math.isfinite(value) else math.inf, dist, ratios)
