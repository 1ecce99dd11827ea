"""An install from a wheel trains: the wheel carries the Hydra configs (``setup.py`` copies ``configs/`` into
``rl_prior/configs/``), and ``rl-prior train`` from that install finds them from any directory.

The wheel is built from a copy of the source tree (so the checkout gets no ``build/``) and installed without
dependencies into a fresh venv, which sees the dependencies of the test's own environment through a ``.pth``
line (a line adds a path without running the ``.pth`` files there, so the checkout's editable finder stays out).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
from conftest import TINY_TRAINING

from rl_prior.paths import REPO_ROOT

pytestmark = pytest.mark.slow
SOURCE_FILES = ("rl_prior", "envs", "configs", "pyproject.toml", "setup.py", "README.md")


def run(*cmd: str | Path, cwd: Path) -> subprocess.CompletedProcess:
    result = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"{cmd}: exit {result.returncode}\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return result


@pytest.fixture(scope="module")
def wheel_venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "source"
    source.mkdir()
    for name in SOURCE_FILES:
        src = REPO_ROOT / name
        ignore = shutil.ignore_patterns("__pycache__", "*.egg-info")
        shutil.copytree(src, source / name, ignore=ignore) if src.is_dir() else shutil.copy(src, source / name)
    pip = (sys.executable, "-m", "pip")
    run(*pip, "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", tmp / "dist", source, cwd=tmp)
    (wheel,) = (tmp / "dist").glob("rl_prior-*.whl")
    venv = tmp / "venv"
    run(sys.executable, "-m", "venv", venv, cwd=tmp)
    site = Path(
        run(
            venv / "bin" / "python", "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])", cwd=tmp
        ).stdout.strip()
    )
    (site / "test_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    run(venv / "bin" / "python", "-m", "pip", "install", "-q", "--no-deps", "--no-index", wheel, cwd=tmp)
    return venv


def test_the_wheel_carries_the_configs_and_imports_from_the_install(wheel_venv: Path, tmp_path: Path) -> None:
    probe = (
        "import rl_prior, rl_prior.paths as p; print(rl_prior.__file__, p.SOURCE_CHECKOUT, p.config_dir(), sep='\\n')"
    )
    out = run(wheel_venv / "bin" / "python", "-c", probe, cwd=tmp_path).stdout.splitlines()
    assert Path(out[0]).is_relative_to(wheel_venv), f"imported {out[0]}, not the installed wheel"
    assert out[1] == "False"
    config = Path(out[2])
    assert config.is_relative_to(wheel_venv) and (config / "train.yaml").is_file()
    shipped = sorted(p.relative_to(config) for p in config.rglob("*.yaml"))
    assert shipped == sorted(p.relative_to(REPO_ROOT / "configs") for p in (REPO_ROOT / "configs").rglob("*.yaml"))


def test_rl_prior_train_runs_from_the_wheel_in_any_directory(wheel_venv: Path, tmp_path: Path) -> None:
    cli = wheel_venv / "bin" / "rl-prior"
    help_text = run(cli, "train", "--help", cwd=tmp_path).stdout
    assert "experiment: " in help_text and "mtp_only" in help_text  # Hydra's help lists the config groups
    run_dir = tmp_path / "run"
    overrides = [*TINY_TRAINING, "optim.steps=2", f"run_dir={run_dir}", f"data.cache_root={tmp_path / 'cache'}"]
    out = run(cli, "train", *overrides, cwd=tmp_path).stdout
    assert (run_dir / "checkpoint.pt").is_file() and (run_dir / "metrics.json").is_file()
    assert "meanADE" in out
