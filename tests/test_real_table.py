"""benchmarks/real_table.py's statistics on hand-built per-actor values: the cells are closed-form means and
standard errors, so a wrong mask, pooling or spread shows as a wrong digit."""

from __future__ import annotations

import math
import statistics
import sys

import numpy as np
import pytest
from benchmark_scripts import load_script

from rl_prior.actions import Action


@pytest.fixture(scope="module")
def real_table():
    yield load_script("real_table")
    del sys.modules["real_table"]


def actors(rt, mean_ade, fle, action, has_future=None, fle_defined=None, along=None, final_defined=None):
    n = len(mean_ade)
    values = {
        "action": np.asarray(action, dtype=np.int64),
        "has_future": np.ones(n, bool) if has_future is None else np.asarray(has_future, bool),
        "mean_ade": np.asarray(mean_ade, dtype=np.float64),
        "min_ade": np.asarray(mean_ade, dtype=np.float64) / 2,
        "point_ade": np.asarray(mean_ade, dtype=np.float64) / 4,
        "along_5s": np.zeros(n) if along is None else np.asarray(along, dtype=np.float64),
        "final_defined": np.ones(n, bool) if final_defined is None else np.asarray(final_defined, bool),
        "fle": np.asarray(fle, dtype=np.float64),
        "fle_defined": np.ones(n, bool) if fle_defined is None else np.asarray(fle_defined, bool),
    }
    return rt.Actors(np.arange(n), values)


def cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip("|").split("|")]


def test_cell_masks_actions_futures_and_undefined_fle(real_table):
    a = actors(real_table, [1.0, 2.0, 3.0, 4.0], [1.0, 0.0, 1.0, 1.0], [0, 0, 1, 0], has_future=[1, 1, 1, 0],
               fle_defined=[1, 0, 1, 1], along=[2.0, -5.0, 0.0, 0.0], final_defined=[1, 0, 1, 1])  # fmt: skip
    assert a.cell("mean_ade", int(Action.STRAIGHT)).tolist() == [1.0, 2.0]  # the actor without a future is out
    assert a.cell("fle", int(Action.STRAIGHT)).tolist() == [1.0]  # and FLE only where it is defined
    assert a.cell("along_5s", int(Action.STRAIGHT)).tolist() == [2.0]  # and the 5 s error where 5 s is logged
    assert a.cell("mean_ade", int(Action.LEFT)).tolist() == [3.0]


def test_trained_row_is_mean_and_se_over_seeds_with_actor_se_and_cv_ratio(real_table):
    straight = [0] * 4
    seeds = {
        0: actors(real_table, [1.0, 2.0, 3.0, 4.0], [0, 0, 1, 1], straight, along=[2.0] * 4),  # mean 2.5, FLE 50 %
        1: actors(real_table, [2.0, 3.0, 4.0, 5.0], [0, 0, 0, 1], straight, along=[4.0] * 4),  # mean 3.5, FLE 25 %
    }
    cv = actors(real_table, [2.0, 2.0, 2.0, 2.0], [0, 0, 0, 0], straight, along=[1.0, 1.0, -1.0, -1.0])
    lines = real_table.table({"row": seeds}, {"constant_velocity": cv}, min_actors=4)
    row, baseline = cells(lines[2]), cells(lines[3])
    assert row[0] == "row (2)" and row[1] == "4"
    actor_se = statistics.stdev([1.0, 2.0, 3.0, 4.0]) / 2  # the same spread in both seeds
    seed_se = statistics.stdev([2.5, 3.5]) / math.sqrt(2)
    assert row[2] == f"3.00 +- {seed_se:.2f} [{actor_se:.2f}]"  # meanADE
    fle_actor_se = statistics.mean([100 * statistics.stdev([0, 0, 1, 1]) / 2, 100 * statistics.stdev([0, 0, 0, 1]) / 2])
    assert row[3] == f"37.50 +- {statistics.stdev([50.0, 25.0]) / math.sqrt(2):.2f} [{fle_actor_se:.2f}]"
    assert row[4].startswith("1.50 +- ")  # minADE: half of meanADE here
    assert row[5].startswith("0.75 +- ")  # pointADE: a quarter here
    assert row[6] == f"3.00 +- {statistics.stdev([2.0, 4.0]) / math.sqrt(2):.2f} [0.00]"  # along-track error at 5 s
    assert row[7] == f"1.50 +- {statistics.stdev([1.25, 1.75]) / math.sqrt(2):.2f}"  # meanADE / CV per seed
    assert baseline[:3] == ["constant_velocity", "4", "2.00 +- 0.00"] and baseline[4:6] == ["=", "="]
    assert baseline[6] == f"0.00 +- {statistics.stdev([1.0, 1.0, -1.0, -1.0]) / 2:.2f}" and baseline[7] == "1.00"
    # left and right have no actors: below min_actors, only the count
    assert row[8] == "0" and set(row[9:15]) == {"-"}


def test_cells_below_min_actors_print_only_their_count(real_table):
    seeds = {0: actors(real_table, [1.0, 2.0, 3.0], [0, 0, 0], [0, 0, 0])}
    cv = actors(real_table, [1.0, 1.0, 1.0], [0, 0, 0], [0, 0, 0])
    row = cells(real_table.table({"row": seeds}, {"constant_velocity": cv}, min_actors=4)[2])
    assert row[1] == "3" and set(row[2:8]) == {"-"}


def test_pooled_concatenates_sources_and_saved_actors_read_back(real_table, tmp_path):
    a = actors(real_table, [1.0, 2.0], [0, 1], [0, 0])
    b = actors(real_table, [5.0], [1], [2])
    both = real_table.pooled([a, b])
    assert both.cell("mean_ade", 0).tolist() == [1.0, 2.0] and both.cell("mean_ade", 2).tolist() == [5.0]
    path = tmp_path / "real-x.npz"
    real_table._save(path, both, "av2_sensor-b41519c15ddc-828e65da")
    back = real_table._load(path, "av2_sensor-b41519c15ddc-828e65da")
    assert all(np.array_equal(back.values[k], both.values[k]) for k in real_table.FIELDS)
    assert real_table._load(path, "av2_sensor-0123456789ab-828e65da") is None  # other samples: scored again
    assert real_table._load(tmp_path / "absent.npz", "x") is None
    np.savez(tmp_path / "old.npz", index=both.index, **{k: both.values[k] for k in real_table.FIELDS[:-1]})
    assert real_table._load(tmp_path / "old.npz", "x") is None  # a file missing a field is scored again
    np.savez(tmp_path / "unnamed.npz", index=both.index, **both.values)
    assert real_table._load(tmp_path / "unnamed.npz", "x") is None  # written before the cache was named
    assert not list(tmp_path.glob("*.tmp*"))  # the atomic write leaves no temporary file
