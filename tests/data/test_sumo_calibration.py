"""The SUMO source's driver and demand parameters (issue 18 item 3): validation, the defaults reproducing the
simulations made before they existed bit for bit, each parameter moving the traffic the measured way, the
named configs (Hydra ``data/sumo=...``) and the calibration objective."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import replace
from importlib.metadata import version

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from sumo_configs import SMALL

from data.test_sumo_traffic import _digest
from rl_prior.data.scenario import Scenario
from rl_prior.data.sumo import SumoConfig, simulate
from rl_prior.data.sumo.calibration import (
    CALIBRATION_FEATURES,
    SEARCH_SPACE,
    Parameter,
    objective,
    parameters_of,
    with_parameters,
)
from rl_prior.data.sumo.config import NAMED_CONFIGS, DriverConfig
from rl_prior.data.sumo.demand import write_routes
from rl_prior.data.sumo.generate import network_of
from rl_prior.data.traffic_stats import PREDICTED, TrafficFeatures, distances, traffic_features
from rl_prior.train import CONFIG_DIR, to_train_config

# ``_digest`` of simulation 1 of SMALL made by the code before DriverConfig and green_scale existed (cd38663),
# SUMO 1.28.0
BEFORE_DRIVER_CONFIG = "8a05e6d66932f8d69804e8c2383fbd4d827ef743333442048a208c454e408d65"


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: DriverConfig(sigma=1.5), "DriverConfig.sigma must be in"),
        (lambda: DriverConfig(accel=0.0), "DriverConfig.accel must be positive"),
        (lambda: DriverConfig(tau=-1.0), "DriverConfig.tau must be positive"),
        (lambda: DriverConfig(speed_dev=2.0), "DriverConfig.speed_dev must be in"),
        (lambda: DriverConfig(min_gap=-0.5), "DriverConfig.min_gap must be >= 0"),
        (lambda: DriverConfig(car_follow_model="Gipps"), "DriverConfig.car_follow_model must be one of"),
        (lambda: SumoConfig(green_scale=0.0), "SumoConfig.green_scale must be positive"),
        (lambda: SumoConfig(entry_rate=-0.1), "SumoConfig.entry_rate must be positive"),
        (lambda: with_parameters(SMALL, {"driver.sigmaa": 0.1}), "unknown SUMO parameter 'driver.sigmaa'"),
        (lambda: with_parameters(SMALL, {"drivers.sigma": 0.1}), "unknown SUMO parameter 'drivers.sigma'"),
        (lambda: Parameter("driver.sigma").value(1.5), "not in \\[0, 1\\]"),
    ],
)
def test_bad_parameters_fail_clearly(make, message):
    with pytest.raises(ValueError, match=message):
        make()
    with pytest.raises(TypeError, match="unexpected keyword argument 'sigmaa'"):
        DriverConfig(sigmaa=0.1)


@pytest.mark.skipif(version("libsumo") != "1.28.0", reason="the digest was recorded with SUMO 1.28.0")
def test_defaults_reproduce_the_simulations_before_them_bit_for_bit():
    """Unset driver attributes are not written (SUMO's class defaults apply) and a green scale of 1 leaves the
    programs alone, so simulation 1 of SMALL (``uncalibrated``) is what the code before these fields made; the
    default is the calibrated source with 45 % / 45 % turns, and ``uncalibrated`` what the default was."""
    simulate.cache_clear()
    assert _digest(simulate(1, SMALL).scenarios) == BEFORE_DRIVER_CONFIG
    assert SumoConfig.uncalibrated() == NAMED_CONFIGS["uncalibrated"] != SumoConfig()
    assert SumoConfig() == SumoConfig.calibrated_drivers() == NAMED_CONFIGS["calibrated_drivers"]
    assert DriverConfig().vtype_attributes() == {"minGap": "2.0"}


def _features(cfg: SumoConfig, seed: int = 1) -> TrafficFeatures:
    scenes = [s for s in simulate(seed, cfg).scenarios if isinstance(s, Scenario)]
    return traffic_features(scenes)


@pytest.fixture(scope="module")
def small_features() -> TrafficFeatures:
    return _features(SMALL)


def test_driver_parameters_move_the_traffic(small_features):
    """A 1 m/s^2 acceleration cap bounds the along-track acceleration (SMALL's drivers reach 2.6 m/s^2;
    0.1 m/s^2 of filter overshoot allowed); a perfect driver (sigma 0) changes speed more over 5 s than a
    dawdling one (sigma 1): measured -19 % and -13 % on simulations 1 and 2, asserted at least 10 %."""
    accel = small_features.values[PREDICTED]["accel_lon"]
    assert np.percentile(accel, 99) > 2.0
    capped = _features(replace(SMALL, driver=DriverConfig(accel=1.0))).values[PREDICTED]["accel_lon"]
    assert np.percentile(capped, 99) < 1.1
    perfect = _features(replace(SMALL, driver=DriverConfig(sigma=0.0))).values[PREDICTED]["speed_change_5s"]
    dawdling = _features(replace(SMALL, driver=DriverConfig(sigma=1.0))).values[PREDICTED]["speed_change_5s"]
    assert dawdling.mean() < 0.9 * perfect.mean()


def test_green_scale_lengthens_the_signal_cycle():
    """Greens twice as long: fewer signal changes in the same recorded windows (measured 288 vs 432 and 144
    vs 540 on simulations 1 and 2)."""

    def changes(cfg: SumoConfig) -> int:
        scenes = [s for s in simulate(1, cfg).scenarios if isinstance(s, Scenario)]
        return sum(int((np.diff(v.astype(int)) != 0).sum()) for s in scenes for v in s.signal_states.values())

    assert changes(replace(SMALL, green_scale=2.0)) < 0.75 * changes(SMALL)


def test_calibrated_drivers_is_calibrated_with_the_uncalibrated_turns():
    """``data/sumo=calibrated_drivers`` composes the fitted drivers, signals and density with 45 % / 45 % turns,
    and so does the default (no ``data/sumo``)."""
    cal, uncal, mixed = SumoConfig.calibrated(), SumoConfig.uncalibrated(), NAMED_CONFIGS["calibrated_drivers"]
    assert mixed == SumoConfig.calibrated_drivers()
    assert (mixed.driver, mixed.entry_rate, mixed.green_scale) == (cal.driver, cal.entry_rate, cal.green_scale)
    assert (mixed.turn_left, mixed.turn_right) == (uncal.turn_left, uncal.turn_right) == (0.45, 0.45)
    assert (cal.turn_left, cal.turn_right) != (mixed.turn_left, mixed.turn_right)
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        composed = to_train_config(compose("train", overrides=["data/sumo=calibrated_drivers"]))
    assert composed.data.sumo == mixed
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        assert to_train_config(compose("train")).data.sumo == mixed


def test_calibrated_config_is_written_loads_and_simulates(tmp_path):
    """``SumoConfig.calibrated()`` is what ``data/sumo=calibrated`` composes, its driver attributes reach
    the motor vehicles' vTypes (not the cyclists'), and it simulates."""
    cal = SumoConfig.calibrated(layouts=SMALL.layouts, warmup_s=SMALL.warmup_s, scenarios_per_simulation=3)
    assert parameters_of(cal) != parameters_of(SumoConfig.uncalibrated())
    for p in SEARCH_SPACE:  # a value the search can give
        value = parameters_of(cal)[p.path]
        assert value in p.choices if p.choices else p.low <= value <= p.high
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        composed = to_train_config(compose("train", overrides=["data/sumo=calibrated", "data.sumo.warmup_s=40"]))
    assert composed.data.sumo == SumoConfig.calibrated(warmup_s=40.0)
    routes = tmp_path / "routes.xml"
    write_routes(network_of(cal, 1).network, cal, 1, 30.0, routes)
    vtypes = {v.get("id"): v.attrib for v in ET.parse(routes).getroot().iter("vType")}
    for name, value in cal.driver.vtype_attributes().items():
        assert vtypes["car"][name] == vtypes["bus_runner"][name] == value
    assert "sigma" not in vtypes["bicycle"] and vtypes["bicycle"]["minGap"] == "2.0"
    scenes = [s for s in simulate(1, cal).scenarios if isinstance(s, Scenario)]
    assert len(scenes) == 18 and traffic_features(scenes).counts[PREDICTED]["moving"] > 100


def test_objective_scores_the_baseline_one_and_a_closer_source_below(small_features):
    """The objective against a reference: the baseline scores exactly 1; the reference itself 0; a feature
    without a baseline distance raises instead of being dropped."""
    reference = _features(SMALL, seed=2)
    baseline = distances(reference.values[PREDICTED], small_features.values[PREDICTED])
    assert objective(reference, small_features, baseline).objective == pytest.approx(1.0)
    itself = objective(reference, reference, baseline)
    assert itself.objective == 0.0 and set(itself.ratios) == set(CALIBRATION_FEATURES)
    with pytest.raises(ValueError, match="feature 'speed' is missing"):
        objective(reference, small_features, {k: v for k, v in baseline.items() if k != "speed"})


def test_search_space_round_trips_through_the_config():
    values = {p.path: p.value(0.5) for p in SEARCH_SPACE}
    assert parameters_of(with_parameters(SMALL, values)) == values
    assert Parameter("driver.car_follow_model", choices=("Krauss", "IDM")).value(1.0) == "IDM"
