"""``rl-prior evaluate`` end to end on two tiny trained runs: planning columns beside the forecasting ones in
the Markdown and CSV tables, and the planning figures in the runs' folders."""

from __future__ import annotations

import csv
import json

import pytest
from hydra import compose, initialize_config_dir

from rl_prior.baselines import BASELINES
from rl_prior.evaluate import ORACLE_ROW
from rl_prior.evaluate import main as evaluate_main
from rl_prior.planning import PLANNING_COLUMNS
from rl_prior.planning.frontier import PROGRESS_WEIGHTS, WEIGHT_KEY
from rl_prior.train import CONFIG_DIR, to_train_config
from rl_prior.training.loop import train

TINY = [
    "data.num_scenarios=4",
    "data.batch_size=32",
    "data.workers=1",
    "model.width=16",
    "model.raster_depth=3",
    "objective.estimator.num_samples=16",
    "progress=false",
    "threads=1",
    "optim.steps=3",
    "log_every=1",
    "evaluate=false",
]


@pytest.mark.slow
def test_evaluate_prints_and_writes_the_planning_columns(tmp_path) -> None:
    runs = []
    for experiment in ("reinforce_reach_route", "mtp_only"):
        run = tmp_path / experiment
        overrides = [*TINY, f"experiment={experiment}", f"data.cache_root={tmp_path / 'cache'}", f"run_dir={run}"]
        with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
            train(to_train_config(compose("train", overrides=overrides)))
        runs.append(str(run))
    assert evaluate_main([*runs, "--out", str(tmp_path / "out"), "--samples", "8", "--figures", "0"]) == 0
    with (tmp_path / "out" / "forecasting.csv").open() as f:
        rows = list(csv.DictReader(f))
    # one row per run, then the baselines and the oracle on the first run's held-out split, planned like the runs
    names = [f"reinforce_reach_route ({runs[0]})", f"mtp_only ({runs[1]})", *BASELINES, ORACLE_ROW]
    assert [r["model"] for r in rows] == names
    for column in PLANNING_COLUMNS[:6]:  # the open-loop metrics are defined on every planned scene
        assert all(int(r[f"{column.header} n"]) > 0 for r in rows)
        assert all(r[column.header] != "nan" for r in rows)
    oracle = rows[-1]
    assert float(oracle["meanADE (m) straight"]) == 0.0  # the logged future forecasts itself
    assert float(oracle["at-fault collision 5s (%)"]) <= float(oracle["collision 5s (%)"])
    assert "collision 5s (%)" in (tmp_path / "out" / "forecasting.md").read_text()
    # the first run at its own progress is itself; every row's frontier is kept with its metrics
    first = rows[0]
    assert float(first["collision @ equal progress (%)"]) == pytest.approx(float(first["collision 5s (%)"]))
    assert float(first["L2 5s @ equal progress (m)"]) == pytest.approx(float(first["L2 5s (m)"]))
    saved = json.loads((tmp_path / runs[1] / "metrics.json").read_text())["planning_frontier"]
    assert [p[WEIGHT_KEY] for p in saved] == list(PROGRESS_WEIGHTS)
    for name in ("plan_comparison.png", "progress_frontier.png"):
        assert (tmp_path / "out" / name).stat().st_size > 10_000
    for run in runs:
        assert (tmp_path / run / "figures" / "scene_forecasts.png").stat().st_size > 10_000
        assert (tmp_path / run / "figures" / "training_curves.png").stat().st_size > 10_000
