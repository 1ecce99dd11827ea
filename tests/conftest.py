"""Shared fixtures. Tests that need the real Argoverse 2 samples use ``av2_root``: they skip with a reason on a
fresh clone without the data, but fail in CI (``CI=true``), where ``../shared`` is always present."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from rl_prior.paths import av2_root as _av2_root
from rl_prior.paths import womd_root as _womd_root


@pytest.fixture(scope="session")
def av2_root() -> Path:
    root = _av2_root()
    if not (root / "forecasting").is_dir():
        msg = f"Argoverse 2 samples not found at {root} (set RL_PRIOR_DATA_ROOT or place them at ../shared/data/av2)"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail("CI: " + msg)
        pytest.skip(msg)
    return root


@pytest.fixture(scope="session")
def womd_file() -> Path:
    """The shared real WOMD scenario (``womd_scenario_input.tfrecord``): skips without it, fails in CI."""
    path = _womd_root() / "womd_scenario_input.tfrecord"
    if not path.is_file():
        msg = f"WOMD sample not found at {path} (set RL_PRIOR_WOMD_ROOT or place it at ../shared/data/womd)"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail("CI: " + msg)
        pytest.skip(msg)
    return path


# a training run small enough for the fast tests: two simulated scenarios, a tiny model, few samples
TINY_TRAINING = [
    "data.num_scenarios=2",
    "data.batch_size=16",
    "data.workers=1",
    "model.width=16",
    "model.raster_depth=2",
    "model.interaction_rounds=1",
    "objective.estimator.num_samples=16",
    "progress=false",
    "logger=none",
    "threads=2",
    "eval_samples=8",
    "eval_figures=0",
]


@pytest.fixture(scope="session")
def sim_cache_root(tmp_path_factory: pytest.TempPathFactory) -> str:
    """A sample cache directory shared by the fast training tests (built by the first run that needs it)."""
    return str(tmp_path_factory.mktemp("sim_cache"))


@pytest.fixture
def tiny_config(sim_cache_root: str, tmp_path: Path):  # noqa: ANN201 (a config factory)
    """``tiny_config(*overrides)``: the ``TrainConfig`` of a tiny run in ``tmp_path/run`` on the shared cache."""
    from hydra import compose, initialize_config_dir

    from rl_prior.train import CONFIG_DIR, to_train_config

    def make(*overrides: str):  # noqa: ANN202
        base = [*TINY_TRAINING, f"data.cache_root={sim_cache_root}", f"run_dir={tmp_path / 'run'}"]
        with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
            return to_train_config(compose("train", overrides=[*base, *overrides]))

    return make
