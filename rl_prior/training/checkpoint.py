"""Atomic checkpoints: written to a temporary file in the same directory, flushed, then renamed over the old
one, so a run killed at any moment leaves either the previous checkpoint or the new one, never half of one.

A checkpoint holds tensors and plain types only (the RNG states too), so it is read with
``torch.load(..., weights_only=True)``: a crafted file cannot run code when loaded. One that needs more is
refused with a message rather than unpickled.

Every tensor of the state is saved with the CRC-32 of its bytes (``CHECKSUMS``, keyed by the tensor's path
in the state, e.g. ``model/policy.head.weight``), and the plain values with one CRC-32 of their JSON form;
``load_checkpoint`` verifies them, so a file damaged in place (bytes zeroed or flipped inside a tensor, which
the zip container does not notice) is refused naming the tensor rather than loaded as slightly wrong
weights. A checkpoint written before checksums existed loads with a warning that it cannot be verified.
"""

from __future__ import annotations

import json
import logging
import os
import pickle
import random
import shutil
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

log = logging.getLogger(__name__)

CHECKSUMS = "checksums"
"""The key of a checkpoint's checksums: ``{tensor path: CRC-32 of its bytes, PLAIN_VALUES: CRC-32}``."""
PLAIN_VALUES = "<plain values>"
"""The checksum entry covering every value of the state that is not a tensor (step, config, history...)."""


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


def _walk(value: Any, path: str, tensors: dict[str, torch.Tensor]) -> Any:
    """``value`` with each tensor replaced by its path (collected into ``tensors``): the plain skeleton."""
    if isinstance(value, torch.Tensor):
        tensors[path] = value
        return f"<tensor {path}>"
    if isinstance(value, dict):
        return {str(k): _walk(v, f"{path}/{k}" if path else str(k), tensors) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_walk(v, f"{path}/{i}", tensors) for i, v in enumerate(value)]
    return value


def _tensor_crc(t: torch.Tensor) -> int:
    """CRC-32 of a tensor's dtype, shape and bytes (a zeroed or flipped byte changes it)."""
    head = zlib.crc32(f"{t.dtype} {tuple(t.shape)}".encode())
    raw = t.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy()
    return zlib.crc32(memoryview(raw), head)


def checksums(state: dict[str, Any]) -> dict[str, int]:
    """``{tensor path: CRC-32}`` of every tensor in ``state`` (nested dicts and lists; ``CHECKSUMS`` left out),
    and ``PLAIN_VALUES``: one CRC-32 of everything else, in JSON."""
    tensors: dict[str, torch.Tensor] = {}
    skeleton = _walk({k: v for k, v in state.items() if k != CHECKSUMS}, "", tensors)
    out = {key: _tensor_crc(t) for key, t in tensors.items()}
    out[PLAIN_VALUES] = zlib.crc32(json.dumps(skeleton, sort_keys=True, default=repr).encode())
    return out


def _damaged(state: dict[str, Any]) -> Iterator[str]:
    """The paths whose checksum differs from the one saved with them (missing or extra ones included)."""
    saved, now = state[CHECKSUMS], checksums(state)
    yield from (key for key in sorted(saved.keys() | now.keys()) if saved.get(key) != now.get(key))


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically, with the ``checksums`` of its tensors and plain values. A failed
    write (disk full, quota, I/O error) removes the temporary file, keeps the previous checkpoint, and raises
    ``CheckpointError`` saying so."""
    path = Path(path)
    state = {**state, CHECKSUMS: checksums(state)}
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
    """The checkpoint at ``path`` (its ``checksums`` verified and removed), or None if there is none; a corrupt
    file, one whose tensors no longer match their checksums, or one holding more than tensors and plain types,
    raises ``CheckpointError`` naming it (and the damaged tensors)."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise CheckpointError(
            f"{path}: refused: the checkpoint holds objects beyond tensors and plain types "
            f"({str(err).splitlines()[-1][:200]}), and unpickling those can run arbitrary code. It was not "
            "written by this version of rl_prior; load it yourself only if you trust where it came from"
        ) from err
    except Exception as err:  # torch raises several types for truncated or foreign files
        msg = f"{path}: unreadable checkpoint ({type(err).__name__}: {err}); delete it to start over"
        raise CheckpointError(msg) from err
    if not isinstance(state, dict) or CHECKSUMS not in state:
        log.warning("%s: written without checksums (an older rl_prior): loaded unverified", path)
        return state
    damaged = list(_damaged(state))
    if damaged:
        more = f" and {len(damaged) - 5} more" if len(damaged) > 5 else ""
        raise CheckpointError(
            f"{path}: damaged checkpoint: {', '.join(damaged[:5])}{more} no longer match the checksums saved with "
            "them (the file changed after it was written); restore it from a copy, or delete it to start over"
        )
    del state[CHECKSUMS]
    return state


CHECKPOINT = "checkpoint.pt"
"""The file name of a run directory's checkpoint."""


def module_weights(state: dict[str, Any], name: str) -> dict[str, torch.Tensor]:
    """The state dict of one module of a checkpoint's ``model`` (``"policy"``, ``"critic"``): its keys without
    the ``"<name>."`` prefix the training loop's ``ModuleDict`` gives them; empty if it has none."""
    prefix = f"{name}."
    return {k[len(prefix) :]: v for k, v in state["model"].items() if k.startswith(prefix)}
