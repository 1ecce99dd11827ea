"""Where the real data lives.

The Argoverse 2 samples are read in place, never copied: the data root is ``$RL_PRIOR_DATA_ROOT`` when set,
else ``../shared/data/av2`` relative to the repository root (the layout of this project's workplace), and any
config may override it. The Waymo Open Motion data likewise: ``$RL_PRIOR_WOMD_ROOT``, else
``../shared/data/womd``.
"""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_AV2_ROOT = REPO_ROOT.parent / "shared" / "data" / "av2"
DEFAULT_WOMD_ROOT = REPO_ROOT.parent / "shared" / "data" / "womd"


def av2_root(override: str | os.PathLike | None = None) -> Path:
    """The Argoverse 2 data root: ``override``, else ``$RL_PRIOR_DATA_ROOT``, else ``../shared/data/av2``."""
    if override is not None:
        return Path(override).expanduser().resolve()
    env = os.environ.get("RL_PRIOR_DATA_ROOT")
    if env:
        return Path(env).expanduser().resolve()
    return DEFAULT_AV2_ROOT


def womd_root(override: str | os.PathLike | None = None) -> Path:
    """The WOMD data root (a download, a folder of shards or one file): ``override``, else
    ``$RL_PRIOR_WOMD_ROOT``, else ``../shared/data/womd``."""
    if override is not None:
        return Path(override).expanduser().resolve()
    env = os.environ.get("RL_PRIOR_WOMD_ROOT")
    return Path(env).expanduser().resolve() if env else DEFAULT_WOMD_ROOT
