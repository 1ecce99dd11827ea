"""The tree is ruff clean (lint and format), as the project's style asks: a style slip fails CI, not review."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

from rl_prior.paths import REPO_ROOT


def ruff() -> list[str]:
    exe = shutil.which("ruff")
    if exe is None:  # the dev extra installs it into the environment beside this interpreter
        try:
            import ruff as _ruff  # noqa: F401
        except ImportError:
            pytest.skip("ruff is not installed (pip install -e '.[dev]')")
        return [sys.executable, "-m", "ruff"]
    return [exe]


@pytest.mark.parametrize("args", [["check", "."], ["format", "--check", "."]], ids=["lint", "format"])
def test_ruff_clean(args: list[str]) -> None:
    out = subprocess.run([*ruff(), *args], cwd=REPO_ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
