"""Shared fixtures. Tests that need the real Argoverse 2 samples use ``av2_root``: they skip with a reason on a
fresh clone without the data, but fail in CI (``CI=true``), where ``../shared`` is always present."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from rl_prior.paths import av2_root as _av2_root


@pytest.fixture(scope="session")
def av2_root() -> Path:
    root = _av2_root()
    if not (root / "forecasting").is_dir():
        msg = (
            f"Argoverse 2 samples not found at {root} (set RL_PRIOR_DATA_ROOT or place them at ../shared/data/av2)"
        )
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail("CI: " + msg)
        pytest.skip(msg)
    return root
