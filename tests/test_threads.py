"""Torch threads that fit the machine (issue 20 row 7): ``threads=0`` is the usable cores (the affinity mask),
and ``import rl_prior`` makes OpenMP's threads sleep rather than spin (``OMP_WAIT_POLICY=PASSIVE``) unless the
user chose a policy or torch was loaded first, in which case several threads are warned about."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from rl_prior.paths import REPO_ROOT
from rl_prior.training.threads import AUTO, resolve_threads, usable_cores


def _python(code: str, **env: str) -> str:
    base = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO_ROOT, env={**base, **env}, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout + done.stderr  # the warning (stderr) after what was printed


def test_auto_is_the_cores_this_process_may_use(monkeypatch) -> None:
    assert resolve_threads(AUTO) == usable_cores() == min(len(os.sched_getaffinity(0)), os.cpu_count())
    assert resolve_threads(3) == 3
    monkeypatch.setenv("LOCAL_WORLD_SIZE", "2")  # torchrun, two processes on this machine: the cores shared out
    assert resolve_threads(AUTO) == max(1, usable_cores() // 2)
    one = "import os; os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})\n"
    one += "from rl_prior.training.threads import usable_cores; print(usable_cores())"
    assert _python(one).splitlines()[0] == "1"


def test_import_sets_a_passive_wait_policy_unless_chosen_or_too_late() -> None:
    show = "import os, rl_prior; print(os.environ.get('OMP_WAIT_POLICY'), rl_prior.OMP_WAIT_POLICY_AT_TORCH_LOAD)"
    assert _python(show).splitlines()[0] == "PASSIVE PASSIVE"
    assert _python(show, OMP_WAIT_POLICY="ACTIVE").splitlines()[0] == "ACTIVE ACTIVE"
    late = "import torch\nimport os, rl_prior\nprint(os.environ.get('OMP_WAIT_POLICY'))\n"
    late += "from rl_prior.training.threads import resolve_threads; print(resolve_threads(2))"
    out = _python(late)
    assert out.splitlines()[:2] == ["None", "2"]
    assert "2 torch threads with OMP_WAIT_POLICY=<unset>: they spin-wait" in out


def test_a_run_records_the_threads_it_used(tiny_config) -> None:
    """``threads=0`` resolves once; the checkpoint keeps the count, so a resume reuses its float sums."""
    from rl_prior.training.checkpoint import load_checkpoint
    from rl_prior.training.loop import train

    cfg = tiny_config("experiment=mtp_only", "optim.steps=1", "evaluate=false", "threads=0")
    train(cfg)
    assert load_checkpoint(f"{cfg.run_dir}/checkpoint.pt")["threads"] == usable_cores()
    with pytest.raises(ValueError, match="threads=-1 must be >= 0"):
        train(tiny_config("threads=-1"))
