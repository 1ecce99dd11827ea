"""Where the real data lives.

The Argoverse 2 samples are read in place, never copied: the data root is ``$RL_PRIOR_DATA_ROOT`` when set,
else ``../shared/data/av2`` relative to the repository root (the layout of this project's workplace), and any
config may override it.
"""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_AV2_ROOT = REPO_ROOT.parent / "shared" / "data" / "av2"


def av2_root(override: str | os.PathLike | None = None) -> Path:
    """The Argoverse 2 data root: ``override``, else ``$RL_PRIOR_DATA_ROOT``, else ``../shared/data/av2``."""
    if override is not None:
        return Path(override).expanduser().resolve()
    env = os.environ.get("RL_PRIOR_DATA_ROOT")
    if env:
        return Path(env).expanduser().resolve()
    return DEFAULT_AV2_ROOT
