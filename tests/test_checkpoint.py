"""Checkpoints (issue rows 17, 20): plain-type RNG states that ``weights_only`` loading accepts, crafted files
refused without running their code, and a failed write (file size limit, as a full disk) leaving the previous
checkpoint and no temporary file."""

from __future__ import annotations

import pathlib
import random
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from rl_prior.training.checkpoint import CheckpointError, load_checkpoint, rng_state, save_checkpoint, set_rng_state


def _draws() -> tuple:
    return torch.rand(3).tolist(), np.random.rand(3).tolist(), [random.random() for _ in range(3)]  # noqa: NPY002


def test_rng_states_round_trip_through_a_weights_only_checkpoint(tmp_path):
    torch.manual_seed(1)
    np.random.seed(2)  # noqa: NPY002
    random.seed(3)
    np.random.randn()  # noqa: NPY002  (leaves a cached gaussian in numpy's state)
    save_checkpoint(tmp_path / "c.pt", {"rng": rng_state(), "step": 5})
    expected = _draws()
    _draws()
    state = load_checkpoint(tmp_path / "c.pt")
    set_rng_state(state["rng"])
    assert _draws() == expected and state["step"] == 5


class _Payload:
    def __init__(self, marker: pathlib.Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (self.marker,))  # what a crafted file could run on a full unpickle


def test_crafted_checkpoint_is_refused_without_running_its_code(tmp_path):
    marker = tmp_path / "code_ran"
    torch.save({"step": 1, "payload": _Payload(marker)}, tmp_path / "c.pt")
    with pytest.raises(CheckpointError, match=r"c\.pt: refused: the checkpoint holds objects beyond tensors"):
        load_checkpoint(tmp_path / "c.pt")
    assert not marker.exists()


def test_failed_write_keeps_the_previous_checkpoint_and_no_tmp(tmp_path):
    """The write runs in a child process with a 256 KB file-size limit (the kernel fails the write with
    EFBIG, as it fails one with ENOSPC on a full disk)."""
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"step": 1, "w": torch.ones(4)})
    script = textwrap.dedent(f"""
        import resource, signal, torch
        from rl_prior.training.checkpoint import CheckpointError, save_checkpoint
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (256 * 1024, 256 * 1024))
        try:
            save_checkpoint({str(path)!r}, {{"step": 2, "w": torch.ones(1_000_000)}})
        except CheckpointError as err:
            print(err)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert f"{path}: writing the checkpoint failed" in out.stdout, out.stderr
    assert "the previous checkpoint is kept" in out.stdout
    assert not list(tmp_path.glob("*.tmp"))
    assert load_checkpoint(path)["step"] == 1
