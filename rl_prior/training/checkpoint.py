"""Atomic checkpoints: written to a temporary file in the same directory, flushed, then renamed over the old
one, so a run killed at any moment leaves either the previous checkpoint or the new one, never half of one.

A checkpoint holds tensors and plain types only (the RNG states too), so it is read with
``torch.load(..., weights_only=True)``: a crafted file cannot run code when loaded. One that needs more is
refused with a message rather than unpickled.
"""

from __future__ import annotations

import os
import pickle
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch


class CheckpointError(RuntimeError):
    """A checkpoint could not be written or read; the message names the file and what to do."""


def rng_state() -> dict[str, Any]:
    """The global generators (numpy's legacy one included: third-party code draws from it), as tensors and
    plain types so ``weights_only`` loading accepts them."""
    name, key, pos, has_gauss, gauss = np.random.get_state()  # noqa: NPY002
    numpy_state = {"name": name, "key": torch.from_numpy(key.astype(np.int64)), "pos": int(pos)}
    numpy_state.update(has_gauss=int(has_gauss), cached_gaussian=float(gauss))
    version, internal, gauss_next = random.getstate()
    python_state = {"version": version, "internal": list(internal), "gauss_next": gauss_next}
    return {"torch": torch.get_rng_state(), "numpy": numpy_state, "python": python_state}


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    key = n["key"].numpy().astype(np.uint32)
    np.random.set_state((n["name"], key, n["pos"], n["has_gauss"], n["cached_gaussian"]))  # noqa: NPY002
    p = state["python"]
    random.setstate((p["version"], tuple(p["internal"]), p["gauss_next"]))


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically. A failed write (disk full, quota, I/O error) removes the
    temporary file, keeps the previous checkpoint, and raises ``CheckpointError`` saying so."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
    except (OSError, RuntimeError) as err:  # torch reports a failed write as a RuntimeError "enforce fail"
        tmp.unlink(missing_ok=True)
        free = shutil.disk_usage(path.parent).free
        kept = "the previous checkpoint is kept" if path.is_file() else "there is no previous checkpoint"
        raise CheckpointError(
            f"{path}: writing the checkpoint failed ({type(err).__name__}: {str(err).splitlines()[0][:200]}); "
            f"{kept}; {free / 1e6:.0f} MB free on {path.parent}: free space (or check quota/permissions) "
            "and resume"
        ) from err
    os.replace(tmp, path)


def load_checkpoint(path: str | Path) -> dict[str, Any] | None:
    """The checkpoint at ``path``, or None if there is none; a corrupt file, or one holding more than tensors
    and plain types, raises ``CheckpointError`` naming it."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise CheckpointError(
            f"{path}: refused: the checkpoint holds objects beyond tensors and plain types "
            f"({str(err).splitlines()[-1][:200]}), and unpickling those can run arbitrary code. It was not "
            "written by this version of rl_prior; load it yourself only if you trust where it came from"
        ) from err
    except Exception as err:  # torch raises several types for truncated or foreign files
        msg = f"{path}: unreadable checkpoint ({type(err).__name__}: {err}); delete it to start over"
        raise CheckpointError(msg) from err


CHECKPOINT = "checkpoint.pt"
"""The file name of a run directory's checkpoint."""
