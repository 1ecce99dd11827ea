"""Checkpoints (issue rows 17, 20): plain-type RNG states that ``weights_only`` loading accepts, crafted files
refused without running their code, a failed write (file size limit, as a full disk) leaving the previous
checkpoint and no temporary file, and a file damaged in place refused naming the tensor (issue 20 row 3)."""

from __future__ import annotations

import logging
import pathlib
import random
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from rl_prior.training.checkpoint import (
    CHECKSUMS,
    CheckpointError,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)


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


def _trained_state() -> dict:
    """What the training loop saves, on a real (small) model after one Adam step."""
    torch.manual_seed(0)
    model = torch.nn.ModuleDict({"policy": torch.nn.Sequential(torch.nn.Linear(64, 64), torch.nn.Linear(64, 8))})
    optimizer = torch.optim.Adam(model.parameters())
    model["policy"](torch.randn(4, 64)).square().sum().backward()
    optimizer.step()
    history = [{"step": 1, "loss": 0.25}]
    return {
        "step": 1,
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "rng": rng_state(),
        "history": history,
    }


def _zero_inside(path: pathlib.Path, tensor: torch.Tensor, n: int = 64) -> None:
    """Zero ``n`` bytes in the middle of ``tensor``'s stored bytes in the file (the zip container keeps
    storages uncompressed, so they appear verbatim)."""
    raw = bytearray(path.read_bytes())
    at = raw.find(tensor.numpy().tobytes())
    assert at > 0, "the tensor's bytes are not in the file"
    middle = at + tensor.numel() * tensor.element_size() // 2
    raw[middle : middle + n] = bytes(n)
    path.write_bytes(bytes(raw))


def test_round_trip_verifies_and_returns_the_state_without_its_checksums(tmp_path):
    state = _trained_state()
    save_checkpoint(tmp_path / "c.pt", state)
    loaded = load_checkpoint(tmp_path / "c.pt")
    assert CHECKSUMS not in loaded and loaded.keys() == state.keys()
    for name, value in state["model"].items():
        assert torch.equal(loaded["model"][name], value), name


def test_bytes_zeroed_inside_a_weight_are_refused_naming_the_tensor(tmp_path):
    """Row 3: 64 zero bytes inside a weight loaded silently (the zip reader checks no CRC of its records)."""
    state = _trained_state()
    save_checkpoint(tmp_path / "c.pt", state)
    weight = state["model"]["policy.0.weight"]
    _zero_inside(tmp_path / "c.pt", weight)
    assert not torch.equal(torch.load(tmp_path / "c.pt", weights_only=True)["model"]["policy.0.weight"], weight)
    with pytest.raises(CheckpointError, match=r"c\.pt: damaged checkpoint: model/policy\.0\.weight no longer match"):
        load_checkpoint(tmp_path / "c.pt")


def test_damaged_optimizer_moments_and_plain_values_are_named(tmp_path):
    state = _trained_state()
    save_checkpoint(tmp_path / "c.pt", state)
    _zero_inside(tmp_path / "c.pt", state["optimizer"]["state"][0]["exp_avg_sq"])
    with pytest.raises(CheckpointError, match=r"damaged checkpoint: optimizer/state/0/exp_avg_sq no longer"):
        load_checkpoint(tmp_path / "c.pt")
    # a checkpoint whose plain values were edited after its checksums were computed
    save_checkpoint(tmp_path / "d.pt", state)
    edited = torch.load(tmp_path / "d.pt", weights_only=True)
    edited["history"][0]["loss"] = 0.5
    torch.save(edited, tmp_path / "d.pt")
    with pytest.raises(CheckpointError, match=r"damaged checkpoint: <plain values> no longer match"):
        load_checkpoint(tmp_path / "d.pt")


def test_a_checkpoint_without_checksums_loads_with_a_warning(tmp_path, caplog):
    """Written by an rl_prior before checksums: still usable, but the log says it was not verified."""
    torch.save({"step": 3, "w": torch.ones(2)}, tmp_path / "old.pt")
    with caplog.at_level(logging.WARNING, logger="rl_prior.training.checkpoint"):
        assert load_checkpoint(tmp_path / "old.pt")["step"] == 3
    assert "old.pt: written without checksums (an older rl_prior): loaded unverified" in caplog.text
