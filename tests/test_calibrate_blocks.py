"""benchmarks/calibrate_blocks.py's candidates: the scaled layouts and turn shares it simulates, and the fast
vehicles' figure it prints, on hand-built features."""

from __future__ import annotations

import numpy as np
import pytest
from benchmark_scripts import load_script

from rl_prior.data.sumo import SumoConfig
from rl_prior.data.traffic_stats import PREDICTED, TrafficFeatures


@pytest.fixture(scope="module")
def blocks():
    return load_script("calibrate_blocks")  # it puts benchmarks/ on sys.path for its sibling script


def test_candidates_scale_every_layout_and_set_both_turn_shares(blocks):
    base = SumoConfig()
    assert blocks.scaled(base, 1.0) is base  # scale 1, no turns: the source as it is
    cfg = blocks.scaled(base, 2.0, 0.25)
    assert cfg.layouts == tuple(f"{name}*2" for name in base.layouts)
    assert (cfg.turn_left, cfg.turn_right) == (0.25, 0.25)
    assert cfg.driver == base.driver and cfg.green_scale == base.green_scale  # the calibrated rest kept
    assert blocks.scaled(cfg, 1.5).layouts == tuple(f"{name}*1.5" for name in base.layouts)  # not "*2*1.5"
    assert blocks.FAST == "speed_change_signed_9+mps" and blocks.FAST in blocks.FEATURES


def test_fast_braking_is_the_mean_signed_change_of_the_fast_band(blocks):
    values = {"speed": np.array([2.0, 5.0, 10.0, 12.0]), blocks.FAST: np.array([-3.0, -1.0])}
    f = TrafficFeatures({PREDICTED: values}, {})
    mean, share, n = blocks.fast_braking(f)
    assert (mean, share, n) == (-2.0, 0.5, 2)
    empty = TrafficFeatures({PREDICTED: {"speed": np.array([1.0]), blocks.FAST: np.zeros(0)}}, {})
    mean, share, n = blocks.fast_braking(empty)
    assert np.isnan(mean) and (share, n) == (0.0, 0)
