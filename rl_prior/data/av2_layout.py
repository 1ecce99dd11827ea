"""What the two AV2 readers share about a download's layout: the official split folders, and the listing of
the item folders under them."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from rl_prior.data.scenario import DataFormatError

SPLITS = ("train", "val", "test")  # the official split folders of a full download


def item_folders(parents: Sequence[Path], root: Path, what: str, layout: str) -> list[Path]:
    """Every non-hidden subfolder of ``parents``, sorted (a stable order); none at all raises, naming ``root``
    and the expected ``layout``. Folders that are not items are listed too: they fail to load, naming the
    file, so the cache build counts and reports them instead of them vanishing."""
    found = sorted(d for p in parents for d in p.iterdir() if d.is_dir() and not d.name.startswith("."))
    if not found:
        raise DataFormatError(f"{root}: no {what} folders; expected layout {layout}")
    return found
