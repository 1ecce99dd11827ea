"""Run-directory locks, config validation and resume checks (issue rows 2, 10, 15, 16)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import pytest
from omegaconf import OmegaConf
from test_training import config

from rl_prior.config import MOVED_KEYS, TrainConfig, upgrade
from rl_prior.locks import LockHeldError
from rl_prior.objectives.estimators import EstimatorConfig
from rl_prior.training.resume import check_resume, config_diff, truncate_csv_logs, validate_config
from rl_prior.training.run_lock import lock_run_dir


@pytest.fixture(scope="module")
def cache_root(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("cache"))


def _plain(cfg: TrainConfig) -> dict:
    return OmegaConf.to_container(OmegaConf.structured(cfg))


def test_second_writer_of_a_run_dir_fails_naming_the_first(tmp_path):
    """Row 10: two trainings into one run dir; the lock goes with its holder, ``kill -9`` included."""
    first = lock_run_dir(tmp_path)
    with pytest.raises(LockHeldError, match=rf"run directory {tmp_path} is in use by pid {os.getpid()} on "):
        lock_run_dir(tmp_path)
    first.release()
    lock_run_dir(tmp_path).release()
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(f"""
            import time
            from rl_prior.training.run_lock import lock_run_dir
            lock = lock_run_dir({str(tmp_path)!r}); print("locked", flush=True); time.sleep(60)
        """)],
        stdout=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(LockHeldError, match=f"pid {holder.pid}"):
            lock_run_dir(tmp_path)
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
        lock_run_dir(tmp_path).release()  # a crashed run never blocks its resume
    finally:
        holder.kill()


def test_default_run_dir_keeps_seeds_apart():
    """Row 10: parallel seeds of one experiment collided in ``runs/<experiment>``."""
    a = OmegaConf.structured(TrainConfig(seed=0))
    b = OmegaConf.structured(TrainConfig(seed=1))
    assert a.run_dir != b.run_dir and a.run_dir.endswith("seed0")


def test_invalid_config_fails_before_any_work():
    """Row 15: ``optim.steps=-1`` trained nothing with rc 0; ``checkpoint_every=0`` / ``log_every=0`` raised
    ZeroDivisionError after start-up."""
    cfg = TrainConfig()
    cfg.optim.steps, cfg.checkpoint_every, cfg.log_every = -1, 0, 0
    with pytest.raises(ValueError, match=r"optim.steps=-1 must be >= 1; checkpoint_every=0 .*; log_every=0"):
        validate_config(cfg)
    with pytest.raises(ValueError, match=r"baseline=leave_one_out needs num_samples >= 2"):
        EstimatorConfig(num_samples=1)
    cfg = TrainConfig()
    cfg.objective.estimator = EstimatorConfig(baseline="none", num_samples=20, rao_blackwell_modes=True)
    with pytest.raises(ValueError, match=r"rao_blackwell_modes needs num_samples a multiple of model.num_modes=16"):
        validate_config(cfg)
    validate_config(TrainConfig())
    from rl_prior.training.loop import train

    cfg = TrainConfig()
    cfg.log_every = 0
    start = time.perf_counter()
    with pytest.raises(ValueError, match="log_every=0 must be >= 1"):
        train(cfg)
    assert time.perf_counter() - start < 5.0  # before the data is built


def test_resume_names_the_differing_keys_and_allows_harmless_ones(tmp_path):
    """Row 16: any change was "different config" without a name; more steps and the progress bar were
    refused. Row 2: another data root was accepted."""
    saved = TrainConfig()
    state = {"config": _plain(saved), "step": 73, "cache_path": "/c/av2_forecasting-abc-111"}
    ckpt = tmp_path / "checkpoint.pt"
    more = TrainConfig()
    more.optim.steps, more.progress, more.data.workers = 500, False, 7
    check_resume(state, _plain(more), "/elsewhere/av2_forecasting-abc-111", ckpt)  # harmless; same data
    fewer = TrainConfig()
    fewer.optim.steps = 50
    with pytest.raises(ValueError, match=r"optim.steps=50 but the checkpoint is already at step 73"):
        check_resume(state, _plain(fewer), "/c/av2_forecasting-abc-111", ckpt)
    other = TrainConfig()
    other.model, other.data.root = replace(other.model, width=16), "/other/av2"
    with pytest.raises(
        ValueError, match=r"different config \(data.root: None -> '/other/av2', model.width: 64 -> 16\)"
    ):
        check_resume(state, _plain(other), "/c/av2_forecasting-abc-111", ckpt)
    with pytest.raises(ValueError, match=r"trained on the samples of /c/av2_forecasting-abc-111, but this run's data"):
        check_resume(state, _plain(TrainConfig()), "/c/av2_forecasting-abc-222", ckpt)
    assert config_diff({"a": {"b": 1}, "c": 2}, {"a": {"b": 3}, "c": 2}) == {"a.b": (1, 3)}


def _older_layout(plain: dict) -> dict:
    """``plain`` with every key of ``MOVED_KEYS`` back where an older checkpoint stored it."""
    out = OmegaConf.to_container(OmegaConf.create(plain))
    for old, new in MOVED_KEYS.items():
        *path, leaf = new.split(".")
        node = out
        for part in path:
            node = node[part]
        value = node.pop(leaf)
        *path, leaf = old.split(".")
        node = out
        for part in path:
            node = node.setdefault(part, {})
        node[leaf] = value
    del out["data"]["samples"]  # before data.samples: the rest of the sample config was the defaults
    return out


def test_an_older_runs_config_resumes_in_todays_layout(tmp_path):
    """Keys renamed or moved since (``MOVED_KEYS``: the estimator's ``kind``, ...) are read where they are now:
    the same run resumes, and a change is named by today's key."""
    ckpt = tmp_path / "checkpoint.pt"
    state = {"config": _older_layout(_plain(TrainConfig())), "step": 3, "cache_path": "/c/sumo-abc-111"}
    assert upgrade(state["config"]) == _plain(TrainConfig())
    check_resume(state, _plain(TrainConfig()), "/c/sumo-abc-111", ckpt)
    other = TrainConfig()
    other.objective.estimator = EstimatorConfig(kind="trajectory")
    with pytest.raises(ValueError, match=r"objective.estimator.kind: 'waypoint' -> 'trajectory'"):
        check_resume(state, _plain(other), "/c/sumo-abc-111", ckpt)


def test_csv_logs_are_cut_back_to_the_resumed_step(tmp_path):
    scalars = tmp_path / "logs" / "scalars"
    scalars.mkdir(parents=True)
    (scalars / "loss.csv").write_text("".join(f"{s},{s / 10}\n" for s in range(1, 9)))
    assert truncate_csv_logs(tmp_path, 5) == 3
    assert (scalars / "loss.csv").read_text() == "".join(f"{s},{s / 10}\n" for s in range(1, 6))


@pytest.mark.slow
def test_resumed_run_logs_each_step_once(tmp_path, cache_root):
    """Row 16 end to end: a checkpoint behind the logs (as after a kill between a log and a checkpoint) is
    resumed with more steps and a harmless change; every CSV has each step exactly once."""
    from rl_prior.training.checkpoint import load_checkpoint
    from rl_prior.training.loop import CHECKPOINT, train

    run = tmp_path / "run"
    common = ["experiment=mtp_only", "logger=csv", "log_every=1", "checkpoint_every=1", "evaluate=false"]
    train(config(run, cache_root, *common, "optim.steps=2"))
    shutil.copy(run / CHECKPOINT, tmp_path / "at2.pt")
    train(config(run, cache_root, *common, "optim.steps=4", "eval_samples=7"))  # more steps: allowed
    shutil.copy(tmp_path / "at2.pt", run / CHECKPOINT)  # the logs now run 2 steps past the checkpoint
    result = train(config(run, cache_root, *common, "optim.steps=4"))
    assert result.steps == 4 and load_checkpoint(run / CHECKPOINT)["step"] == 4
    csvs = list(Path(run).rglob("scalars/*.csv"))
    assert csvs
    for csv in csvs:
        assert [int(line.split(",")[0]) for line in csv.read_text().splitlines()] == [1, 2, 3, 4], csv
    with pytest.raises(ValueError, match=r"model.width: 32 -> 16"):
        train(config(run, cache_root, *common, "optim.steps=4", "model.width=16"))
